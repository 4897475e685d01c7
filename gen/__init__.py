"""tankctl: passive, strictly prioritised multi-task compliance controllers as C.

Generator side (this package): robots, the Pinocchio/CasADi bridge, task specs, the
symbolic control laws and C generation. `tankctl.runtime` compiles and loads the
generated C; `tankctl.tools` holds the independent numeric reference and MuJoCo tooling.

The public Python API, importable from here (loaded on first use, so `import tankctl`
stays cheap):
- `load_spec(name_or_path)` / `parse_spec(dict)`: a validated spec;
- `compiled_controller(spec)`: its generated C, compiled (cached) and loaded, with
  `init`, `step`, `task_values`, `params(**by_name)` and the layouts' sizes;
- `generate(spec, out_dir)`: NAME.c, NAME.h, NAME.pc, CMakeLists.txt (and the library).
"""

__version__ = "0.1.0"

_API = {"load_spec": "tankctl.spec.load", "parse_spec": "tankctl.spec.load",
        "compiled_controller": "tankctl.pipeline", "generate": "tankctl.pipeline"}
__all__ = ["__version__", *_API]


def __getattr__(name: str):
    if name in _API:
        import importlib

        return getattr(importlib.import_module(_API[name]), name)
    raise AttributeError(f"module 'tankctl' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_API))
