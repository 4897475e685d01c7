"""`tankctl check --payload-mass`: the spec under other payload masses.

Each mass replaces robot.payload.mass (the default of payload_mass, so the controller and
the simulated plant carry it); the centre of mass stays, the inertia scales with the mass
(the same shape, heavier), or, for a spec whose payload mass is 0, is a 1 kg/dm^3 cube's.
"""

from __future__ import annotations

import math

from tankctl.errors import SpecError
from tankctl.spec.load import parse_spec
from tankctl.spec.model import Spec


def _masses(text: str) -> list[float]:
    try:
        masses = [float(v) for v in str(text).split(",")]
    except ValueError:
        masses = []
    if not masses or not all(math.isfinite(m) and m >= 0.0 for m in masses):
        raise SpecError("--payload-mass", text, "payload masses >= 0 [kg], comma separated (e.g. 0,1,2)")
    return masses


def payload_specs(spec: Spec, text: str) -> list[tuple[float, Spec]]:
    """[(mass, the spec carrying that payload)] for the masses in `text`."""
    if spec.payload is None:
        raise SpecError("--payload-mass", text, "a spec with robot.payload (the frame the payload is fixed in)")
    pl, out = spec.payload, []
    for m in _masses(text):
        if pl.mass_kg > 0.0:
            inertia = [v * m / pl.mass_kg for v in pl.inertia_kgm2]
        else:
            i = m * (m / 1000.0) ** (2.0 / 3.0) / 6.0  # a cube of side (m / 1000)^(1/3)
            inertia = [i, 0.0, 0.0, i, 0.0, i]
        raw_pl = {"frame": pl.frame, "mass": m, "com": list(pl.com_m), "inertia": inertia}
        raw = {**spec.raw, "robot": {**spec.raw["robot"], "payload": raw_pl}}
        out.append((m, parse_spec(raw, source=f"{spec.name} with {m:g} kg")))
    return out
