"""The parsed task spec: plain frozen dataclasses, and the vector layouts of the C API.

Both the symbolic generator and the independent numeric reference consume these; the
layouts are the contract between the generated C, its header and every caller.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass, field

import numpy as np

METHODS = ("classical", "previous", "proposed")
TASK_TYPES = ("position", "orientation", "joint")


@dataclass(frozen=True)
class ExtraFrameSpec:
    name: str
    parent: str
    translation_m: tuple[float, float, float]
    rpy_rad: tuple[float, float, float]


@dataclass(frozen=True)
class RobotSpec:
    name: str  # example-robot-data / shipped name, or a file path
    lock: dict[str, float]  # joint name -> locked angle [rad] (or position [m])
    frames: tuple[ExtraFrameSpec, ...]
    # Reflected motor inertia [kg m^2]: None (the robot file's), a scalar, a per-joint
    # tuple, or sorted (joint, value) pairs.
    armature: float | tuple | None = None


@dataclass(frozen=True, eq=False)
class Task:
    """One level of the hierarchy (index 0 is the highest priority)."""

    name: str
    type: str  # "position" | "orientation" | "joint"
    frame: str | None  # position, orientation
    joint: str | None  # joint
    axes: np.ndarray | None  # position: (m, 3) unit rows in the base (world) frame
    K: np.ndarray  # (m, m) SPD stiffness [N/m, Nm/rad]; orientation: k I
    D: np.ndarray  # (m, m) SPD damping [Ns/m, Nms/rad]
    saturation: float | None  # bound on the elastic force [N or Nm]; None = unsaturated
    K_P: float | None  # previous method drift gain [1/s]
    beta: float  # damping refill coefficient in [0, 1]
    prismatic: bool = False  # a joint task on a prismatic joint: values in m, not rad
    # Set-point shaping (control-step.md, "Set-point shaping"); 0 = off.
    rate_limit: float = 0.0  # [m/s, rad/s; orientation: rad/s along the geodesic]
    time_constant: float = 0.0  # first-order filter [s]
    # Commanded force (control-step.md, "Commanded forces"): in the coordinates of F_i (position:
    # N along the task axes, orientation: world-frame moment Nm, joint: Nm or N); None: the task
    # has none (no parameter slot); its runtime value is the parameter force_NAME.
    force: np.ndarray | None = None

    @property
    def dim(self) -> int:
        """m_i: the number of task coordinates (and rows of J_i)."""
        return self.K.shape[0]

    @property
    def xd_size(self) -> int:
        """Entries of this task in the desired-value vector (orientation: R_d row-major)."""
        return 9 if self.type == "orientation" else self.dim

    @property
    def err_size(self) -> int:
        """Entries of this task's error in diag (orientation: the angle only)."""
        return 1 if self.type == "orientation" else self.dim


@dataclass(frozen=True)
class Tank:
    E0: float  # initial tank energy [J]
    E_min: float  # lower limit [J] (the paper's underline E_t), > 0
    E_max: float  # overflow level [J] (the paper's bar E_t)
    delta_alpha: float  # width of the valve's smoothing layer (15) [J], >= 0
    settle: bool = False  # settle each sample's exact work through the tank (control-step.md)
    pays_setpoints: bool = False  # energy-budget mode: the tank pays every set-point move (control-step.md)
    # settled samples only: the settlements may draw the tank down to (1 - reserve) E_min, below
    # the level where the hierarchy is ceded; the command refills it by braking (control-step.md)
    reserve: float = 0.5


@dataclass(frozen=True, eq=False)
class Barrier:
    """Joint-limit barrier (control-step.md, "Limits"): per joint, limits and gains; a joint
    with both limits infinite (continuous) has none."""

    lower: np.ndarray  # (n,) [rad or m]; -inf: no lower limit
    upper: np.ndarray  # (n,) [rad or m]; +inf: no upper limit
    margin: np.ndarray  # (n,) width of the layer inside each limit where it acts [rad or m], > 0
    stiffness: np.ndarray  # (n,) [Nm/rad or N/m], >= 0
    damping: np.ndarray  # (n,) inside the layer [Nms/rad or Ns/m], >= 0


@dataclass(frozen=True, eq=False)
class Limits:
    """Limits the step enforces itself (spec key `limits`); None: that limit is off."""

    torque: np.ndarray | None  # (n,) bound on |tau_j| (the whole commanded torque) [Nm]
    torque_rate: np.ndarray | None  # (n,) bound on |tau_j(k) - tau_j(k-1)| / dt [Nm/s]
    barrier: Barrier | None
    preset: str | None = None  # the preset the values came from (documentation only)
    # "yield": the rate bound yields to braking where no command inside it fits the stores
    # (tools/docs/derivations.md, section 9); "absolute": it holds, the unpaid work is reported
    rate_policy: str = "yield"


@dataclass(frozen=True)
class Payload:
    """A rigid body fixed in a frame of the robot (spec key `robot.payload`): a tool or a
    grasped object. Its values are the defaults of the runtime parameters payload_mass,
    payload_com and payload_inertia, which enter M, C and g of the generated step."""

    frame: str  # the frame it is fixed in
    mass_kg: float
    com_m: tuple[float, float, float]  # its centre of mass in the frame [m]
    # about the centre of mass, in the frame's axes [kg m^2]: xx, xy, xz, yy, yz, zz
    inertia_kgm2: tuple[float, float, float, float, float, float]


def inertia_is_physical(I6, tol: float = 1e-12) -> bool:
    """A rotational inertia about the centre of mass (xx, xy, xz, yy, yz, zz) that a body can
    have: Sigma = tr(I)/2 1 - I (its second moment of mass) positive semidefinite, which is I
    positive semidefinite and the triangle inequality I_xx + I_yy >= I_zz (and permutations)."""
    xx, xy, xz, yy, yz, zz = (float(v) for v in I6)
    I = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
    if not np.all(np.isfinite(I)):
        return False
    sigma = 0.5 * np.trace(I) * np.eye(3) - I
    scale = max(np.abs(I).max(), 1e-300)
    return bool(np.linalg.eigvalsh(sigma).min() >= -tol * scale)


@dataclass(frozen=True)
class SetpointStep:
    t_s: float  # time of the step [s]
    task: int  # index of the task
    offset: np.ndarray | None  # added to the initial set-point (orientation: rotation vector, world frame [rad])
    value: np.ndarray | None  # absolute set-point (orientation: R_d row-major)


@dataclass(frozen=True, eq=False)
class PayloadChange:
    """scenario.payload: the plant carries `value` (parameter layout: mass, com [3], inertia
    [6]) in robot.payload's frame from t_s on; the controller is told at tell_s (None: never)."""

    t_s: float
    value: np.ndarray
    tell_s: float | None


@dataclass(frozen=True)
class Scenario:
    dq0: np.ndarray  # initial joint velocity [rad/s]
    duration_s: float
    steps: tuple[SetpointStep, ...]
    initial: dict[int, np.ndarray] = field(default_factory=dict)  # task -> set-point at t=0
    trajectories: tuple = ()  # moving set-points (gen/spec/trajectory.py), each on one task
    scene: object = None  # a contact surface in the plant (gen/spec/scene.py TableScene); None: free space
    payload_changes: tuple = ()  # PayloadChange, in time order (needs robot.payload)


@dataclass(frozen=True, eq=False)
class Spec:
    name: str
    robot: RobotSpec
    method: str
    sample_time_s: float
    tank: Tank | None  # None for the classical method
    tasks: tuple[Task, ...]
    q0: np.ndarray  # [rad]
    scenario: Scenario
    singular_threshold: float  # epsilon of the singularity valve (tools/docs/control-step.md)
    damping_limit: float | None  # bound on each task's sampled damper ratio dt*|X_ii D_i| (None: off)
    raw: dict  # the validated YAML content; its canonical JSON is what the hash covers
    limits: Limits | None = None  # joint-limit barrier, torque and torque-rate limits (None: off)
    payload: Payload | None = None  # a tool or grasped object in M, C, g (None: none, no parameters)

    @property
    def sha256(self) -> str:
        """Hash of the canonical spec content (not of the file's formatting or comments)."""
        import hashlib
        import json

        canonical = json.dumps(self.raw, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(canonical.encode()).hexdigest()

    @property
    def controller_sha256(self) -> str:
        """Hash of what the controller is made of: the spec without its `plant:` and `scenario:`
        sections (which only the simulator reads), so a plant- or scenario-only change (another
        trajectory, another duration) neither changes nor recompiles the C."""
        import hashlib
        import json

        raw = {k: v for k, v in self.raw.items() if k not in ("plant", "scenario")}
        canonical = json.dumps(raw, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(canonical.encode()).hexdigest()

    @property
    def n(self) -> int:
        return int(self.q0.shape[0])


# ---------------------------------------------------------------- vector layouts


@dataclass(frozen=True)
class Slot:
    name: str
    offset: int
    size: int
    unit: str
    doc: str


def _pack(slots: list[tuple[str, int, str, str]]) -> tuple[Slot, ...]:
    out, k = [], 0
    for name, size, unit, doc in slots:
        out.append(Slot(name, k, size, unit, doc))
        k += size
    return tuple(out)


def _task_unit(task: Task) -> str:
    if task.type == "joint":
        return "m" if task.prismatic else "rad"
    return {"position": "m", "orientation": "1"}[task.type]


@functools.lru_cache(maxsize=512)  # pure in the (immutable) spec; called in every step of the reference
def xd_layout(spec: Spec) -> tuple[Slot, ...]:
    """Desired values: per task, position in task coordinates, joint value, or R_d."""
    slots = []
    for t in spec.tasks:
        if t.type == "orientation":
            slots.append((f"{t.name}", 9, "1", f"R_d of {t.frame}, world <- desired, row-major"))
        elif t.type == "position":
            slots.append((f"{t.name}", t.dim, "m", f"position of {t.frame} along the task axes"))
        else:
            what = "position of prismatic" if t.prismatic else "angle of"
            slots.append((f"{t.name}", 1, _task_unit(t), f"{what} joint {t.joint}"))
    return _pack(slots)


@functools.lru_cache(maxsize=512)  # pure in the (immutable) spec; called in every step of the reference
def xd_dot_layout(spec: Spec) -> tuple[Slot, ...]:
    """Set-point velocities: per task, the rate of its set-point in the coordinates of J_i dq."""
    slots = []
    for t in spec.tasks:
        if t.type == "orientation":
            slots.append((f"{t.name}", 3, "rad/s", f"angular velocity of R_d of {t.frame}, world frame"))
        elif t.type == "position":
            slots.append((f"{t.name}", t.dim, "m/s", f"velocity of the set-point of {t.frame} along the task axes"))
        else:
            slots.append((f"{t.name}", 1, "m/s" if t.prismatic else "rad/s", f"rate of the set-point of joint {t.joint}"))
    return _pack(slots)


def has_forces(spec: Spec) -> bool:
    """Some task commands a force (parameters force_NAME, diag force_valve and force_power)."""
    return any(t.force is not None for t in spec.tasks)


def pays_setpoints(spec: Spec) -> bool:
    """Energy-budget mode: the tank pays the set-point's moves and its velocity's damping work."""
    return spec.method == "proposed" and spec.tank is not None and spec.tank.pays_setpoints


@functools.lru_cache(maxsize=512)  # pure in the (immutable) spec; called in every step of the reference
def state_layout(spec: Spec) -> tuple[Slot, ...]:
    """Controller state. state[0] is the tank energy [J] (0 and unused for classical)."""
    slots = [("tank_energy", 1, "J", "tank energy E_t" if spec.method != "classical" else "unused (0)")]
    if spec.method == "previous":
        for t in spec.tasks[1:]:
            if t.type == "orientation":
                slots.append((f"{t.name}_hat", 9, "1", f"R_hat of task {t.name}, row-major"))
            else:
                slots.append((f"{t.name}_hat", t.dim, _task_unit(t), f"x_hat of task {t.name}"))
    slots += _tuning_state(spec)
    if settles(spec):
        slots += _settle_state(spec)
    if spec.limits is not None and spec.limits.torque_rate is not None:
        slots.append(("tau_command", spec.n, "Nm", "torque commanded by the previous call (the rate limit's reference)"))
    return _pack(slots)


def pays_stiffness(spec: Spec) -> bool:
    """Whether stiffness changes are paid through the tank (K_used in the state)."""
    return spec.method != "classical"


def _tuning_state(spec: Spec) -> list[tuple[str, int, str, str]]:
    """The stiffness in use (tank-paid laws) and the shaped set-point of each task."""
    slots = []
    if pays_stiffness(spec):
        for t in spec.tasks:
            slots.append((f"K_used_{t.name}", stiffness_size(t), "as K", f"stiffness in use of task {t.name} (K layout)"))
            if t.saturation is not None:
                slots.append((f"saturation_used_{t.name}", 1, "N or Nm", f"saturation bound in use of task {t.name}"))
        if spec.payload is not None:
            slots.append(("payload_used", 10, "kg, m, kg m^2", "the payload in use (mass, com, inertia as the "
                          "parameters): it moves to the requested one as far as the tank pays its kinetic energy"))
    for t in spec.tasks:
        slots.append((f"setpoint_{t.name}", t.xd_size, "as xd", f"shaped set-point of task {t.name} (xd layout)"))
    return slots


def settles(spec: Spec) -> bool:
    """Whether the step settles each sample's exact work through the tank."""
    return spec.method != "classical" and spec.tank is not None and spec.tank.settle


def _settle_state(spec: Spec) -> list[tuple[str, int, str, str]]:
    """What a settling step keeps from the previous call (control-step.md, 'Settled samples')."""
    return [
        ("settle_ready", 1, "1", "1 if the previous call's sample can be settled, else 0"),
        ("settle_base", 1, "J", "tau_k^T q_k - U(q_k) + V(x_k; xd_k) - dissipation - booked tank change of call k "
         "(+ the moving set-points' damper work, default mode)"),
        ("settle_dissipation", 1, "J", "Delta_k: the dissipation call k meant for its sample (covers its settlement first)"),
        ("tau_prev", spec.n, "Nm", "torque of the previous call, held over the sample"),
        ("xd_prev", layout_size(xd_layout(spec)), "as xd", "xd of the previous call (xd layout)"),
    ]


SETTLE_DIAG = (
    ("settled", 1, "J", "energy taken from the tank this call for the previous sample (< 0: refunded)"),
    ("unsettled", 1, "J", "part of it the tank could not pay above E_min (S rose by it beyond W_ext - dissipation)"),
    ("dissipation", 1, "J", "Delta of the previous sample: the damping dissipation the law meant (not refilled)"),
)


LIMITS_DIAG = (
    ("V_barrier", 1, "J", "joint-limit barrier potential (part of S)"),
    ("barrier_joints", 1, "1", "number of joints inside their barrier layer this step"),
    ("saturated", 1, "1", "number of joints whose torque the bound |tau| <= tau_max clipped this step"),
    ("rate_limited", 1, "1", "number of joints whose torque the rate bound clipped this step"),
    ("rate_yielded", 1, "1", "number of joints braked beyond the rate bound this step (rate_policy yield: no command "
     "inside it fitted the tank and the springs)"),
    ("clip_energy", 1, "J", "dt dq^T (tau - tau_law): the clipping's work this sample as booked (drawn from the tank)"),
    ("unaccounted", 1, "J", "part of clip_energy the tank could not pay above E_min (S may rise by it)"),
)


DIAG_HEAD = (
    ("storage", 1, "J", "storage function S (26) at this sample"),
    ("kinetic", 1, "J", "1/2 dq^T M dq"),
    ("potential", 1, "J", "sum of the task potentials V_i"),
    ("tank_energy", 1, "J", "tank energy E_t at this sample (0 for classical)"),
    ("alpha", 1, "1", "valve alpha used this step (previous: 1 active, 0 not)"),
    ("gamma", 1, "1", "overflow valve gamma used this step"),
    ("tank_power", 1, "W", "dE_t/dt used for this step's tank update"),
    ("conditioning", 1, "1", "rho: smallest pivot of J M^-1 J^T relative to its diagonal (1 decoupled, 0 singular)"),
    ("hierarchy_valve", 1, "1", "sigma: 1 full hierarchy, < 1 ceded near a singularity (rho < 2 eps)"),
)


@functools.lru_cache(maxsize=512)  # pure in the (immutable) spec; called in every step of the reference
def diag_layout(spec: Spec) -> tuple[Slot, ...]:
    slots = list(DIAG_HEAD)
    for t in spec.tasks:
        slots.append((f"V_{t.name}", 1, "J", f"potential of task {t.name}"))
    for t in spec.tasks:
        slots.append((f"damping_scale_{t.name}", 1, "1",
                      f"factor on D of task {t.name} this step (1: as specified; < 1: limited for the sampled loop)"))
    for t in spec.tasks:
        if t.type == "orientation":
            slots.append((f"err_{t.name}", 1, "rad", f"rotation angle between R and R_d of {t.name}"))
        else:
            slots.append((f"err_{t.name}", t.dim, _task_unit(t), f"x - x_d of task {t.name}"))
    for t in spec.tasks:
        slots.append((f"stiffness_{t.name}", 1, "N/m or Nm/rad",
                      f"mean diagonal of the stiffness in use of task {t.name} (tank-paid laws: moves toward the requested one)"))
    slots.append(("stiffness_blend", 1, "1",
                  "fraction of the requested stiffness change made this step (1: all of it, or none requested)"))
    for t in spec.tasks:
        slots.append((f"setpoint_{t.name}", t.xd_size, "as xd", f"shaped set-point of task {t.name} used this step"))
    slots.append(("command_power", 1, "W", "sum_i xd_dot_i^T F_i: the power the moving set-points put in "
                  "(the command port; energy-budget mode: drawn from the tank)"))
    slots.append(("command_damper_power", 1, "W", "the dampers' share of command_power, sum_i xd_dot_i^T "
                  "(-D_i (xdot_i - xd_dot_i)) with the rates each damper acts on (the springs' share is the move of "
                  "V_i's set-point, seen exactly in S at the next sample)"))
    if pays_setpoints(spec):
        slots.append(("setpoint_advance", 1, "1", "fraction of the set-point's requested move the tank paid this step "
                      "(1: all of it; < 1: the set-point lags)"))
        for t in spec.tasks:
            slots.append((f"setpoint_lag_{t.name}", 1, "m or rad",
                          f"distance from xd to the set-point in use of task {t.name} (orientation: the angle)"))
    if has_forces(spec):
        slots.append(("force_valve", 1, "1", "fraction of the commanded forces applied (tank laws: fades as the tank "
                      "empties; classical: 1)"))
        slots.append(("force_power", 1, "W", "the commanded forces' power drawn from the tank this step (0: classical)"))
    if spec.payload is not None and pays_stiffness(spec):
        slots.append(("payload_blend", 1, "1", "how far the payload in use moved to the requested one this step "
                      "(1: it is in use; < 1: the tank could not pay its kinetic energy yet)"))
    if settles(spec):
        slots += SETTLE_DIAG
    if spec.limits is not None:
        slots += LIMITS_DIAG
    return _pack(slots)


def layout_size(slots: tuple[Slot, ...]) -> int:
    return sum(s.size for s in slots)


# ---------------------------------------------------------------- runtime parameters
#
# The parameter vector of NAME_step (NAME_NPARAMS doubles). Each entry is a ParamSlot: its
# name, size, unit, doc, the spec's value (the default) and the rule NAME_check_params
# applies. To add parameters (e.g. a new option of the step), append entries in
# `_param_entries`: the layout macros, NAME_default_params, NAME_check_params (C) and the
# reference's check follow from the list.

# Check rules (the C check and tankctl.tools.reference.params implement each):
PARAM_RULES = {
    "spd": "symmetric positive definite (row-major m x m)",
    "finite": "every entry finite",
    "positive": "every entry > 0",
    "nonneg": "every entry >= 0",
    "unit": "in [0, 1]",
    "half_open": "in (0, 0.5)",
    "limit_or_off": "in (0, 2), or 0 (off)",
    "above_E_min": "> E_min",
    "inertia": "a physical inertia about the centre of mass (xx, xy, xz, yy, yz, zz): "
               "tr(I)/2 - I positive semidefinite (I positive semidefinite, I_xx + I_yy >= I_zz and permutations)",
}


@dataclass(frozen=True)
class ParamSlot:
    name: str
    offset: int
    size: int
    unit: str
    doc: str
    default: tuple[float, ...]
    rule: str  # a key of PARAM_RULES


def stiffness_size(task: Task) -> int:
    """Entries of K in the parameter vector: orientation k; saturated (diagonal) K its
    diagonal; else the full row-major m x m."""
    if task.type == "orientation":
        return 1
    return task.dim if task.saturation is not None else task.dim**2


def stiffness_entries(task: Task) -> tuple[float, ...]:
    """K of the spec in its parameter layout (stiffness_size entries)."""
    if task.type == "orientation":
        return (float(task.K[0, 0]),)
    if task.saturation is not None:
        return tuple(float(v) for v in np.diag(task.K))
    return tuple(float(v) for v in task.K.reshape(-1))


def _param_entries(spec: Spec) -> list[tuple[str, int, str, str, tuple[float, ...], str]]:
    out = []
    tank_law = spec.method != "classical"
    for k, t in enumerate(spec.tasks):
        kunit = "Nm/rad" if t.type == "orientation" else ("N/m" if t.type == "position" else "Nm/rad")
        krule = "positive" if stiffness_size(t) != t.dim**2 or t.dim == 1 else "spd"
        what = "k (K = k I)" if t.type == "orientation" else ("diagonal of K" if t.saturation is not None else "K, row-major")
        out.append((f"K_{t.name}", stiffness_size(t), kunit, f"stiffness of task {t.name}: {what}",
                    stiffness_entries(t), krule))
        out.append((f"D_{t.name}", t.dim**2, kunit.replace("/", "s/"), f"damping of task {t.name}, row-major",
                    tuple(float(v) for v in t.D.reshape(-1)), "spd"))
        if t.saturation is not None:
            out.append((f"saturation_{t.name}", 1, "N or Nm", f"bound on the elastic force of task {t.name}",
                        (float(t.saturation),), "positive"))
        if spec.method == "previous" and k > 0:
            out.append((f"K_P_{t.name}", 1, "1/s", f"drift gain of task {t.name}", (float(t.K_P),), "nonneg"))
        if tank_law:
            out.append((f"beta_{t.name}", 1, "1", f"damping refill of task {t.name}", (float(t.beta),), "unit"))
        out.append((f"rate_limit_{t.name}", 1, "m/s or rad/s", f"set-point rate limit of task {t.name} (0: off)",
                    (float(t.rate_limit),), "nonneg"))
        out.append((f"time_constant_{t.name}", 1, "s", f"set-point filter time constant of task {t.name} (0: off)",
                    (float(t.time_constant),), "nonneg"))
        if t.force is not None:
            out.append((f"force_{t.name}", t.dim, "N or Nm", f"commanded force of task {t.name} (in F's coordinates)",
                        tuple(float(v) for v in t.force), "finite"))
    if tank_law:
        tank = spec.tank
        out.append(("E_min", 1, "J", "tank lower limit", (tank.E_min,), "positive"))
        out.append(("E_max", 1, "J", "tank overflow level", (tank.E_max,), "above_E_min"))
        out.append(("delta_alpha", 1, "J", "width of the valve's smoothing layer", (tank.delta_alpha,), "nonneg"))
    out.append(("singular_threshold", 1, "1", "epsilon of the singularity valve", (spec.singular_threshold,), "half_open"))
    out.append(("damping_limit", 1, "1", "bound on each task's sampled damper ratio (0: off)",
                (0.0 if spec.damping_limit is None else spec.damping_limit,), "limit_or_off"))
    if spec.payload is not None:
        pl = spec.payload
        out.append(("payload_mass", 1, "kg", f"mass of the payload fixed in {pl.frame}", (pl.mass_kg,), "nonneg"))
        out.append(("payload_com", 3, "m", f"the payload's centre of mass in {pl.frame}", tuple(pl.com_m), "finite"))
        out.append(("payload_inertia", 6, "kg m^2", f"the payload's inertia about its centre of mass, {pl.frame} "
                    "axes: xx, xy, xz, yy, yz, zz", tuple(pl.inertia_kgm2), "inertia"))
    return out


@functools.lru_cache(maxsize=512)  # pure in the (immutable) spec; called in every step of the reference
def params_layout(spec: Spec) -> tuple[ParamSlot, ...]:
    """Runtime parameters: per task K, D, saturation, K_P, beta and set-point shaping; the
    tank's E_min, E_max, delta_alpha; the singularity threshold; the damping limit; with
    `robot.payload`, the payload's mass, centre of mass and inertia."""
    out, k = [], 0
    for name, size, unit, doc, default, rule in _param_entries(spec):
        assert len(default) == size and rule in PARAM_RULES, name
        out.append(ParamSlot(name, k, size, unit, doc, default, rule))
        k += size
    return tuple(out)


def default_params(spec: Spec) -> np.ndarray:
    """The spec's values in the parameter layout."""
    return np.array([v for s in params_layout(spec) for v in s.default], dtype=float)


def c_macro(name: str) -> str:
    """The C macro suffix of a layout entry (`NAME_PARAM_<this>`, `NAME_DIAG_<this>`, ...)."""
    return re.sub(r"[^A-Za-z0-9]", "_", name).upper()


def macro_collision(spec: Spec) -> tuple[str, Slot, Slot] | None:
    """(layout, slot a, slot b): the first two entries of one layout whose C macros are the
    same (task names can make them so: K_P of task `r` and K of task `p_r`), else None."""
    for kind, layout in (("XD", xd_layout), ("STATE", state_layout), ("DIAG", diag_layout), ("PARAM", params_layout)):
        seen: dict[str, Slot] = {}
        for s in layout(spec):
            m = c_macro(s.name)
            if m in seen:
                return kind, seen[m], s
            seen[m] = s
    return None
