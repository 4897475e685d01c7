"""`tankctl bench`: the measurements (`harness`, with the C loop `bench_step.c`), the command
and its table (`main`), the scaling rows (`scale`) and the hand-written C++ peer (`peer/`)."""
