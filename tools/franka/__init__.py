"""The generated controller over the libfranka protocol (pylibfranka), on a franky-sim
server or a real Franka arm: server lifecycle, the torque loop, logs and figures."""
