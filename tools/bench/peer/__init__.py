"""The benchmark's peer: the control step hand-written in C++ on Pinocchio (double) and Eigen.

`build_peer()` compiles tools/bench/peer/peer.cpp once per environment (cached like the bridge);
`run_peer_check` / `run_peer_bench` run it on samples of (q, dq, xd, dt, state[, params]):
the step follows the runtime parameter vector like the generated C (none: the spec's values).
"""

from .build import build_peer, peer_config, run_peer_bench, run_peer_check

__all__ = ["build_peer", "peer_config", "run_peer_bench", "run_peer_check"]
