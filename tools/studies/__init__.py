"""Studies: runs, tables and figures on one frame (`frame`). `simulate` and `demo` are the
`tankctl simulate` and `tankctl demo` commands; `interaction` the contact scenes' audit;
`shaping`, `settle` and `limits` the README's studies (`python -m tankctl.tools.studies.NAME`)."""
