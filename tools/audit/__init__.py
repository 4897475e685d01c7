"""Independent energy audits of the generated controllers (tankctl.tools.audit.energy)."""
