"""The closed loop compiled: `loop.c` (the generated step and mj_step in one C loop) built
once per MuJoCo version and compiler against the headers and library MuJoCo's wheel ships,
cached like the bridge, and called through ctypes once per chunk of samples."""

from .build import NativeLoop, choose, native_loop, run_chunks

__all__ = ["NativeLoop", "choose", "native_loop", "run_chunks"]
