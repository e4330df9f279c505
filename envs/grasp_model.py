"""The grasp task's model, configuration and control schedule (METHOD.md §5, thesis §5.2-5.3).

This module holds everything that the MJX rollout (``envs/grasp.py``) and the plain-MuJoCo
reference (``envs/grasp_reference.py``) share, so that both run the same attempt:

* ``GraspConfig``: physics settings, durations, success test, reward parameters, grasp3 pose.
* ``build_models(config)``: the simulation ``MjModel`` (explicit contact pairs of fingers,
  brick and tray floor only) and the *check* ``MjModel`` (same bodies and joints, pairs of
  fingers and palm with the brick and the floor, with a margin), plus the settled brick state
  and the mount servo gains.
* ``control_schedule``: the open-loop controls of one attempt, written against an array
  module (numpy for the reference, jax.numpy for MJX), so the control logic is one function.
* ``sanitize_actions`` and ``grasp_reward``: the guards and the reward r = s + r_l.
* The brick's pose as a context (``grasp7_pose``): ``CONTEXT_LOW/HIGH``, ``check_contexts``,
  ``sanitize_contexts``, ``brick_start_qpos``, ``brick_rest_centre`` and the planar rigid
  motion of actions with the brick, ``actions_at_pose`` / ``actions_at_default``.

One attempt (METHOD §5): the brick rests in its settled pose; the open gripper (pads 0.04 m
from the TCP each) is placed exactly at the pose; from t = 0 the gripper servo closes towards
the commanded gap; from ``close_time`` the mount lifts the hand by ``lift_height`` along world
z on a minimum-jerk profile over ``lift_time``; then it holds for ``hold_time``.  Success: the
brick's centre rose by at least ``success_lift`` and both fingers are within ``contact_tol`` of
the brick (body or studs) at the end, and the attempt started free of penetration and stayed
finite.

Action x = (px, py, pz, roll, pitch, yaw, gap): (px, py, pz) is the TCP in world metres,
(roll, pitch, yaw) the extrinsic x-y-z angles (R = Rz(yaw) Ry(pitch) Rx(roll)), gap the pad
distance commanded after closing.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
from typing import Any, NamedTuple

import mujoco
import numpy as np

__all__ = [
    "GraspConfig",
    "GraspModels",
    "GRASP7_LOW",
    "GRASP7_HIGH",
    "GRASP3_LOW",
    "GRASP3_HIGH",
    "BRICK_CENTRE",
    "BRICK_HALF_SIZE",
    "MAX_OPENING",
    "MODELS_DIR",
    "SCENE_XML",
    "build_models",
    "control_schedule",
    "sanitize_actions",
    "grasp_reward",
    "penalised_depth",
    "expand_grasp3_np",
    "near_brick_actions",
    "CONTEXT_LOW",
    "CONTEXT_HIGH",
    "DEFAULT_CONTEXT",
    "check_contexts",
    "check_contexts_if_concrete",
    "sanitize_contexts",
    "brick_start_qpos",
    "brick_rest_centre",
    "actions_at_pose",
    "actions_at_default",
]

#: models/ (the MJCF scene and the shipped policies): envs/models inside an installed wheel
#: (package data, pyproject.toml), else models/ at the top of the source tree.
MODELS_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "models")
if not os.path.isdir(MODELS_DIR):
    MODELS_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "models")
SCENE_XML = os.path.join(MODELS_DIR, "grasp_scene.xml")

#: Centre of the brick's body box at rest (its bottom face's centre is (0.6, 0, 0)), mu_t.
BRICK_CENTRE = np.array([0.6, 0.0, 0.0048], np.float64)
#: Half sizes of the brick's body box (31.8 x 15.8 x 9.6 mm).
BRICK_HALF_SIZE = np.array([0.0159, 0.0079, 0.0048], np.float64)
#: Largest pad distance of the open gripper; the gap's upper bound.
MAX_OPENING = 0.08
#: Pad opening of each finger (distance of its pad from the TCP) when the gripper is open.
_OPEN_Q = MAX_OPENING / 2

GRASP7_LOW = np.array([0.5, -0.1, 0.0, -np.pi, -np.pi, -np.pi, 0.0], np.float32)
GRASP7_HIGH = np.array([0.7, 0.1, 0.1, np.pi, np.pi, np.pi, MAX_OPENING], np.float32)
GRASP3_LOW = GRASP7_LOW[[0, 1, 5]].copy()
GRASP3_HIGH = GRASP7_HIGH[[0, 1, 5]].copy()

#: The brick's pose on the tray as a context c = (x, y, yaw) (``grasp7_pose``): the centre of
#: its bottom face within +-5 cm of the default (0.6, 0) in x and y, any yaw (the sampler
#: draws [-pi, pi); yaw = pi is accepted, the same pose as -pi).
CONTEXT_LOW = np.array([0.55, -0.05, -np.pi], np.float32)
CONTEXT_HIGH = np.array([0.65, 0.05, np.pi], np.float32)
#: The pose of the brick in the scene file and in the targets without a context.
DEFAULT_CONTEXT = np.array([0.6, 0.0, 0.0], np.float32)

_INTEGRATORS = {"euler": mujoco.mjtIntegrator.mjINT_EULER,
                "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST}
_CONES = {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL,
          "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC}
_SOLVERS = {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG}

_MOUNT_JOINTS = ("mount_x", "mount_y", "mount_z", "mount_yaw", "mount_pitch", "mount_roll")
_HAND_GEOMS = ("finger_left", "finger_right", "palm")
_OBSTACLE_GEOMS = ("brick_body", "brick_studs", "floor")


@dataclasses.dataclass(frozen=True)
class GraspConfig:
    """Settings of one grasp attempt; every default is justified in docs/grasp.md.

    Physics:
      timestep: s.  integrator: "euler" (semi-implicit) or "implicitfast".
      implicit_damping: with "euler", integrate the joint damping implicitly (MuJoCo's default;
      it refactors the mass matrix every step, a Cholesky that jaxlib 0.10's CPU backend can
      deadlock on when it runs beside the solver's, see docs/grasp.md); off by default: the
      servos' damping is stable explicitly at these gains.  cone: "pyramidal" or "elliptic".  solver: "newton" or "cg".
      iterations, ls_iterations: constraint-solver and line-search iteration caps.
      contact_timeconst: solref time constant of all contact pairs (s); 0 means 2 * timestep
      (the stiffest that MuJoCo's reference safety allows).  contact_dampratio: solref's
      damping ratio.  contact_stiffness, contact_damping: when > 0, MuJoCo's direct solref
      (-stiffness, -damping) instead of (timeconst, dampratio): the reference acceleration
      -b v - k d(r) r with k = stiffness / dmax^2 and b = damping / dmax (1/s^2, 1/s; the
      reference safety clamp of the time constant does not apply), each replacing its half of
      the time-constant form (the time constant form has k = 1 / (dmax tc dampratio)^2,
      b = 2 / (dmax tc)); the default (-11719, -250) is the damping of (8 ms, 1) with 3/4 of its
      spring, so contact_timeconst and contact_dampratio act only where contact_stiffness and
      contact_damping are set to 0.  contact_solimp: (dmin, dmax, width) or (dmin, dmax,
      width, midpoint, power) of the pairs (midpoint 0.5, power 2 when left out).
      pad_friction: sliding friction of finger-brick pairs.  floor_friction: of brick-floor
      and finger-floor pairs.  finger_condim_floor: condim of the finger-floor pairs.
      use_stud_pairs: simulate finger-stud contacts (the stud envelope box).
    Gripper and mount:
      finger_force: the constant finger force F (N): the servo saturates at +-F.
      finger_kp: servo stiffness on the pad distance (N/m); the force is F whenever the pads
        stand more than F / finger_kp short of the commanded gap.
      finger_damping: joint damping of each finger (N s/m): closing speed F / damping.
      finger_profile: () (the gripper's set point is the gap from t = 0: the pads close at
        F / damping) or (v_0, q_1, v_1, ..., q_n, v_n): the set point follows a planned
        closing, each pad from the open 0.04 m towards the TCP at v_0 (m/s) down to q_1 (m
        from the TCP), then at v_1 down to q_2, ..., then at v_n, never below the gap
        (``control_schedule``); the pads track it while F / damping exceeds the planned speed.
      mount_bandwidth: natural frequency (rad/s) of the critically damped mount servos.
    Attempt:
      close_time, lift_time, hold_time: phase durations (s); lift_height: m.
    Success and flags:
      success_lift: brick rise that counts (m).  contact_tol: a finger touches the brick when
      their distance is below this (m).  penetration_tol: a start pose penetrates when a
      hand geom is deeper than this in the brick or the floor (m).
      settle_time: time the brick settles on the floor before the attempts (s, plain MuJoCo).
    Reward (thesis §5.3): r = log(success_high or success_low) + log N(|mu_g - mu_t|; l, v),
      plus optional shaping terms from what the simulator knows (all 0 by default, the
      thesis's reward; ``grasp_reward`` has the formula; nats, each >= 0):
      reward_tilt: kappa of the hand-orientation term kappa (cos(roll) cos(pitch) - 1), the
        cosine of the angle between the fingers' axis and the brick's down axis (world -z).
      reward_penetration: subtracted from an attempt whose start pose penetrates.
      reward_depth: subtracted per cm of the start pose's penetration depth (the deepest hand
        geom in the brick or the floor; 0 for a free start), a slope out of the obstacles.
      floor_margin: with reward_depth, the depth towards the floor is measured from a plane this
        far above it (m; 0, the default, is the floor itself): a start whose lowest hand geom
        clears the floor by less than floor_margin pays reward_depth per cm of the shortfall, a
        slope towards grasps that keep a margin to the floor under pose errors. The start test
        (penetration, the parked hand) is unchanged.
      reward_contact: added per finger touching the brick at the end.
      reward_lift: added at full rise, reward_lift * clip(lift / success_lift, 0, 1).
    grasp3 (METHOD §5): the fixed pz, roll, pitch and gap.
    impl: MJX backend ("jax").
    matmul_precision: jax.default_matmul_precision of the MJX rollout ("highest": true float32
      products; "default": the backend's choice, TF32 on recent NVIDIA GPUs).
    """

    timestep: float = 0.004
    integrator: str = "euler"
    implicit_damping: bool = False
    cone: str = "pyramidal"
    solver: str = "newton"
    iterations: int = 4
    ls_iterations: int = 2
    contact_timeconst: float = 0.008
    contact_dampratio: float = 1.0
    contact_stiffness: float = 11719.0
    contact_damping: float = 250.0
    contact_solimp: tuple = (0.95, 0.99, 0.001)
    pad_friction: float = 1.5
    floor_friction: float = 0.5
    finger_condim_floor: int = 1
    use_stud_pairs: bool = False
    finger_force: float = 2.0
    finger_kp: float = 2000.0
    finger_damping: float = 10.0
    finger_profile: tuple = ()
    mount_bandwidth: float = 100.0
    close_time: float = 0.17
    lift_time: float = 0.08
    hold_time: float = 0.03
    lift_height: float = 0.1
    success_lift: float = 0.05
    contact_tol: float = 0.001
    penetration_tol: float = 1e-4
    settle_time: float = 0.3
    success_high: float = 1.0
    success_low: float = 0.01
    reward_l: float = 0.0
    reward_v: float = 0.0025
    reward_tilt: float = 0.0
    reward_penetration: float = 0.0
    reward_depth: float = 0.0
    floor_margin: float = 0.0
    reward_contact: float = 0.0
    reward_lift: float = 0.0
    grasp3_pz: float = 0.009
    grasp3_roll: float = 0.0
    grasp3_pitch: float = 0.0
    grasp3_gap: float = 0.005
    impl: str = "jax"
    matmul_precision: str = "highest"

    def __post_init__(self):
        def positive(name):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"GraspConfig.{name} must be a positive number, got {value!r}")

        for name in ("timestep", "finger_force", "finger_kp", "finger_damping",
                     "mount_bandwidth", "close_time", "lift_time", "lift_height",
                     "success_lift", "contact_tol", "penetration_tol", "settle_time",
                     "success_high", "success_low", "reward_v", "contact_dampratio",
                     "pad_friction", "floor_friction"):
            positive(name)
        for name in ("reward_tilt", "reward_penetration", "reward_depth", "floor_margin", "reward_contact",
                     "reward_lift", "contact_timeconst", "contact_stiffness", "contact_damping"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value)
                                               and value >= 0):
                raise ValueError(f"GraspConfig.{name} must be a finite number >= 0, got {value!r}")
        if not (isinstance(self.hold_time, (int, float)) and self.hold_time >= 0):
            raise ValueError(f"GraspConfig.hold_time must be >= 0, got {self.hold_time!r}")
        if self.floor_margin and not self.reward_depth:
            raise ValueError(f"GraspConfig.floor_margin = {self.floor_margin} acts only through reward_depth, "
                             f"which is 0")
        if self.floor_margin > 0.05:
            raise ValueError(f"GraspConfig.floor_margin is in metres and at most 0.05 (5 cm), "
                             f"got {self.floor_margin!r}")
        if self.integrator not in _INTEGRATORS:
            raise ValueError(f"GraspConfig.integrator must be one of {sorted(_INTEGRATORS)}, "
                             f"got {self.integrator!r}")
        if self.cone not in _CONES:
            raise ValueError(f"GraspConfig.cone must be one of {sorted(_CONES)}, got {self.cone!r}")
        if self.solver not in _SOLVERS:
            raise ValueError(
                f"GraspConfig.solver must be one of {sorted(_SOLVERS)}, got {self.solver!r}")
        for name in ("iterations", "ls_iterations"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"GraspConfig.{name} must be an int >= 1, got {value!r}")
        if self.finger_condim_floor not in (1, 3):
            raise ValueError(
                f"GraspConfig.finger_condim_floor must be 1 or 3, got {self.finger_condim_floor!r}")
        imp = self.contact_solimp
        if len(imp) not in (3, 5) or not 0 < imp[0] <= imp[1] < 1 or not imp[2] > 0 or (
                len(imp) == 5 and not (0 < imp[3] < 1 and imp[4] >= 1)):
            raise ValueError(f"GraspConfig.contact_solimp must be (dmin, dmax, width[, midpoint, "
                             f"power]) with 0 < dmin <= dmax < 1, width > 0, 0 < midpoint < 1, "
                             f"power >= 1, got {self.contact_solimp!r}")
        implicit = self.implicit_damping or self.integrator == "implicitfast"
        omega = self.mount_bandwidth
        if not _servo_stable(omega ** 2, 2 * omega, self.timestep, implicit):
            raise ValueError(
                f"GraspConfig.mount_bandwidth {omega} rad/s is too stiff for timestep "
                f"{self.timestep} (the critically damped mount servo would be unstable)")
        if self.success_lift > self.lift_height:
            raise ValueError(f"GraspConfig.success_lift {self.success_lift} exceeds "
                             f"lift_height {self.lift_height}")
        if not 0.0 <= self.grasp3_gap <= MAX_OPENING:
            raise ValueError(f"GraspConfig.grasp3_gap must lie in [0, {MAX_OPENING}], "
                             f"got {self.grasp3_gap!r}")
        if not GRASP7_LOW[2] <= self.grasp3_pz <= GRASP7_HIGH[2]:
            raise ValueError(f"GraspConfig.grasp3_pz must lie in [0, 0.1], got {self.grasp3_pz!r}")
        if self.matmul_precision not in ("default", "high", "highest"):
            raise ValueError(f"GraspConfig.matmul_precision must be default, high or highest, "
                             f"got {self.matmul_precision!r}")
        if self.impl != "jax":
            raise ValueError(f"GraspConfig.impl must be 'jax', got {self.impl!r}")
        prof = tuple(self.finger_profile)
        if prof and not (len(prof) % 2 == 1 and all(
                isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in prof)
                and all(a > b for a, b in zip((_OPEN_Q,) + prof[1::2], prof[1::2]))):
            raise ValueError(f"GraspConfig.finger_profile must be () or (v_0, q_1, v_1, ..., "
                             f"q_n, v_n), all > 0, {_OPEN_Q} > q_1 > ... > q_n, got {prof!r}")
        # the finger servo with both fingers on the tendon: stiffness 2 kp per finger, mass
        # 20 g + 30 g armature
        m_f = 0.05
        if not _servo_stable(2 * self.finger_kp / m_f, self.finger_damping / m_f, self.timestep,
                             implicit):
            raise ValueError(f"GraspConfig.finger_kp {self.finger_kp} / finger_damping "
                             f"{self.finger_damping} are unstable at timestep {self.timestep}")

    @property
    def num_steps(self) -> int:
        """Physics steps of one attempt: (close + lift + hold) / timestep, rounded."""
        return int(round((self.close_time + self.lift_time + self.hold_time) / self.timestep))


def _servo_stable(k: float, b: float, dt: float, implicit_damping: bool) -> bool:
    """Stability of x'' = -k x - b x' (per unit mass) under MuJoCo's semi-implicit Euler, with
    a 30% margin: implicit damping needs dt^2 k < 2 (2 + dt b); explicit damping
    dt^2 k < 4 - 2 dt b (and dt b < 2)."""
    kh, bh = dt * dt * k, dt * b
    bound = 2 * (2 + bh) if implicit_damping else 4 - 2 * bh
    return bh < 2 and kh < 0.7 * bound


class GraspModels(NamedTuple):
    """Compiled models and the facts both rollouts need.

    sim: the simulation MjModel.  check: the check MjModel (same qpos layout).
    brick_qpos: (7,) settled free-joint pose of the brick.  kp, kv: (6,) mount servo gains
    (kv is the mount joints' damping).  mount_mass: (6,) diagonal of the mount's mass matrix.
    """

    sim: Any
    check: Any
    brick_qpos: np.ndarray
    kp: np.ndarray
    kv: np.ndarray
    mount_mass: np.ndarray


def _configure_spec(spec: mujoco.MjSpec, config: GraspConfig, servo: tuple | None) -> None:
    opt = spec.option
    opt.timestep = config.timestep
    opt.integrator = int(_INTEGRATORS[config.integrator])
    opt.cone = int(_CONES[config.cone])
    opt.solver = int(_SOLVERS[config.solver])
    opt.iterations = config.iterations
    opt.ls_iterations = config.ls_iterations
    eulerdamp = int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
    if config.integrator == "euler" and not config.implicit_damping:
        opt.disableflags |= eulerdamp
    else:
        opt.disableflags &= ~eulerdamp
    solref = [-config.contact_stiffness if config.contact_stiffness else
              config.contact_timeconst or 2 * config.timestep,
              -config.contact_damping if config.contact_damping else config.contact_dampratio]
    solimp = list(config.contact_solimp) + [0.5, 2.0][len(config.contact_solimp) - 3:]
    names = {pair.name for pair in spec.pairs}
    if config.use_stud_pairs:  # the scene file leaves them out (the default)
        for side in ("left", "right"):
            if f"{side}_studs" not in names:
                pair = spec.add_pair()
                pair.name, pair.geomname1, pair.geomname2 = (f"{side}_studs", f"finger_{side}",
                                                             "brick_studs")
    for pair in spec.pairs:
        pair.solref = solref
        pair.solimp = solimp
        pad = pair.name in ("left_brick", "right_brick", "left_studs", "right_studs")
        mu = config.pad_friction if pad else config.floor_friction
        pair.friction = [mu, mu, 0.005, 0.0001, 0.0001]
        pair.condim = config.finger_condim_floor if pair.name in ("left_floor",
                                                                   "right_floor") else 3
    if not config.use_stud_pairs:
        for pair in list(spec.pairs):
            if pair.name in ("left_studs", "right_studs"):
                spec.delete(pair)
        # the stud envelope still belongs to the start and end tests (check model)
    grip = spec.actuator("gripper")
    grip.gainprm[0] = config.finger_kp
    grip.biasprm[1] = -config.finger_kp
    grip.forcerange = [-config.finger_force, config.finger_force]
    for name in ("finger_left", "finger_right"):
        spec.joint(name).damping[0] = config.finger_damping
    if servo is not None:
        kp, kv = servo
        for i, name in enumerate(_MOUNT_JOINTS):
            spec.joint(name).damping[0] = kv[i]
            act = spec.actuator(name)
            act.gainprm[0] = kp[i]
            act.biasprm[1] = -kp[i]


def _mount_mass(model: mujoco.MjModel) -> np.ndarray:
    """Diagonal of the mass matrix on the 6 mount dofs at the home pose (upright hand)."""
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_forward(model, data)
    full = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, full)
    return np.diag(full)[:6].copy()


def _settle_brick(model: mujoco.MjModel, settle_time: float) -> np.ndarray:
    """Brick pose after ``settle_time`` s on the floor with the hand parked (plain MuJoCo)."""
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    for _ in range(int(round(settle_time / model.opt.timestep))):
        mujoco.mj_step(model, data)
    qpos = data.qpos[8:15].copy()
    if not np.all(np.isfinite(qpos)) or abs(qpos[2] - BRICK_CENTRE[2]) > 1e-3:
        raise ValueError(f"the brick did not settle on the floor: qpos {qpos}")
    return qpos


@functools.lru_cache(maxsize=16)
def build_models(config: GraspConfig = GraspConfig()) -> GraspModels:
    """Compile the simulation and check models for ``config`` (cached per config)."""
    spec = mujoco.MjSpec.from_file(SCENE_XML)
    _configure_spec(spec, config, None)
    mount_mass = _mount_mass(spec.compile())
    omega = config.mount_bandwidth
    kp = mount_mass * omega ** 2
    kv = 2.0 * omega * mount_mass
    _configure_spec(spec, config, (kp, kv))
    sim = spec.compile()

    check_spec = spec.copy()
    for pair in list(check_spec.pairs):
        check_spec.delete(pair)
    for hand in _HAND_GEOMS:
        for obstacle in _OBSTACLE_GEOMS:
            pair = check_spec.add_pair()
            pair.name = f"check_{hand}_{obstacle}"
            pair.geomname1 = obstacle if obstacle == "floor" else hand
            pair.geomname2 = hand if obstacle == "floor" else obstacle
            pair.margin = config.contact_tol
    check = check_spec.compile()
    brick_qpos = _settle_brick(sim, config.settle_time)
    return GraspModels(sim=sim, check=check, brick_qpos=brick_qpos, kp=kp, kv=kv,
                       mount_mass=mount_mass)


def sanitize_actions(x, low, high, xp=np):
    """Guard actions: non-finite entries -> box centre, then clip to the box.

    Args:
      x: (N, D) actions.  low, high: (D,) box.  xp: numpy or jax.numpy.
    Returns:
      (x_safe (N, D), finite (N,) bool: the action was finite).
    """
    low = xp.asarray(low, x.dtype)
    high = xp.asarray(high, x.dtype)
    finite = xp.all(xp.isfinite(x), axis=-1)
    x = xp.where(xp.isfinite(x), x, 0.5 * (low + high))
    return xp.clip(x, low, high), finite


def control_schedule(pose, gap, config: GraspConfig, kp, kv, mount_mass, xp=np):
    """Open-loop controls of a batch of attempts.

    The control of step k (applied from t_k = k dt to t_{k+1}) uses the reference at t_{k+1}:
    mount ctrl_i = q_ref_i + (kv_i / kp_i) v_ref_i + (M_ii / kp_i) a_ref_i, i.e. a position
    servo kp (q_ref - q) + kv (v_ref - qdot) + M a_ref, whose kv term is the joint damping.
    Only mount z moves: z_ref = pz + h S(u), u = clip((t - close_time) / lift_time, 0, 1),
    S(u) = 10u^3 - 15u^4 + 6u^5 (minimum jerk).  The gripper's ctrl (the pad distance) is the
    gap throughout, or with ``config.finger_profile`` = (v_0, q_1, v_1, ..., q_n, v_n)
    max(gap, 2 q(t)): each pad's planned distance from the TCP, q(0) = 0.04, falls at v_i from
    q_i to q_{i+1} (q_0 = 0.04, reached at t_i), q(t) = q_i - v_i (t - t_i), and at v_n past q_n.

    Args:
      pose: (N, 6) mount targets (px, py, pz, yaw, pitch, roll) in joint order.
      gap: (N,) commanded pad distance.
    Returns:
      (N, T, 7) controls, T = config.num_steps.
    """
    num = config.num_steps
    dt = config.timestep
    t = (xp.arange(num, dtype=pose.dtype) + 1) * dt
    u = xp.clip((t - config.close_time) / config.lift_time, 0.0, 1.0)
    h, tl = config.lift_height, config.lift_time
    s = u ** 3 * (10 - 15 * u + 6 * u ** 2)
    ds = 30 * u ** 2 * (1 - u) ** 2 / tl
    dds = 60 * u * (1 - u) * (1 - 2 * u) / tl ** 2
    z_ctrl = h * s + (kv[2] / kp[2]) * h * ds + (mount_mass[2] / kp[2]) * h * dds  # (T,)
    ctrl_mount = xp.broadcast_to(pose[:, None, :], (pose.shape[0], num, 6))
    offset = xp.zeros((num, 6), pose.dtype)
    if xp is np:
        offset[:, 2] = z_ctrl
    else:
        offset = offset.at[:, 2].set(z_ctrl)
    grip = xp.clip(gap, 0.0, MAX_OPENING)[:, None, None]
    if config.finger_profile:
        speeds, stops = config.finger_profile[0::2], config.finger_profile[1::2]
        planned = _OPEN_Q - speeds[0] * t
        q_i, t_i = _OPEN_Q, 0.0
        for v_prev, q_next, v in zip(speeds, stops, speeds[1:]):
            t_i += (q_i - q_next) / v_prev
            q_i = q_next
            planned = xp.where(t < t_i, planned, q_i - v * (t - t_i))
        grip = xp.maximum(grip, 2 * planned[None, :, None].astype(grip.dtype))
    grip = xp.broadcast_to(grip, (pose.shape[0], num, 1))
    return xp.concatenate([ctrl_mount + offset[None], grip], axis=-1)


def start_qpos(pose, brick_qpos, xp=np):
    """(N, 15) initial qpos: mount at the pose, fingers open, brick settled.

    brick_qpos: (7,) one brick pose for every attempt, or (N, 7) one per attempt
    (``brick_start_qpos``).
    """
    n = pose.shape[0]
    fingers = xp.full((n, 2), _OPEN_Q, pose.dtype)
    if brick_qpos.ndim == 1:
        brick = xp.broadcast_to(xp.asarray(brick_qpos, pose.dtype)[None], (n, 7))
    else:
        brick = xp.asarray(brick_qpos, pose.dtype)
    return xp.concatenate([pose, fingers, brick], axis=-1)


def mount_pose(x, xp=np):
    """(N, 7) actions -> ((N, 6) mount targets in joint order (px, py, pz, yaw, pitch, roll),
    (N,) gap)."""
    return xp.stack([x[:, 0], x[:, 1], x[:, 2], x[:, 5], x[:, 4], x[:, 3]], axis=-1), x[:, 6]


#: Where a start-penetrating attempt's hand is parked instead (0.3 m above the brick).
PARKED_POSE = np.array([0.6, 0.0, 0.3, 0.0, 0.0, 0.0], np.float64)


def penalised_depth(dist0, floor_margin: float = 0.0, xp=np):
    """The start pose's depth for ``reward_depth`` (m, >= 0) from its signed distances.

    dist0: (N, hand geoms, obstacles) signed distances (m) with the floor as the last obstacle
    (``grasp_geometry.check_distances``). depth = max(0, -min over hand x brick geoms,
    floor_margin - min over hand geoms of the floor distance): the deepest hand geom in the brick,
    or the deepest below the plane ``floor_margin`` above the floor. With floor_margin = 0 it is
    the start pose's penetration depth, -min(dist0), clipped at 0.
    """
    brick = -xp.min(dist0[..., :-1], axis=(-2, -1))
    floor = floor_margin - xp.min(dist0[..., -1], axis=-1)
    return xp.maximum(xp.maximum(brick, floor), 0.0)


def grasp_reward(action, success, config: GraspConfig, xp=np, *, centre=None, start_penetration=None,
                 contact_left=None, contact_right=None, lift=None, start_depth=None):
    """r = s + r_l (thesis §5.3) + the optional shaping terms of ``config``.

    s = log(success_high) if success else log(success_low);
    r_l = log N(d; l, v) = -(d - l)^2 / (2 v) - log(2 pi v) / 2, d = |mu_g - mu_t|, mu_g the
    TCP (the action's position), mu_t the brick's rest centre: ``BRICK_CENTRE``, or per attempt
    ``centre`` (N, 3) (``brick_rest_centre`` of the brick poses);
    shaping (each weight a ``GraspConfig`` field, 0 by default):
      + reward_tilt * (cos(roll) cos(pitch) - 1): cos(roll) cos(pitch) is the cosine of the angle
        between the fingers' axis R (0, 0, -1) and world -z, the brick's down axis at rest
        (R = Rz(yaw) Ry(pitch) Rx(roll); yaw turns about that axis and does not enter);
      - reward_penetration * start_penetration;
      - reward_depth * start_depth / 0.01 (start_depth >= 0 in m: how deep the start pose's deepest
        hand geom lies in the brick or below the plane floor_margin above the floor, 0 when it
        starts free and clear of that plane; ``penalised_depth`` computes it);
      + reward_contact * (contact_left + contact_right) (fingers touching the brick at the end);
      + reward_lift * clip(lift / success_lift, 0, 1) (the brick's rise).
    The outcome terms are largest on a success; the tilt term lies in [-2 kappa, 0], so a success
    still outranks every failure at the same TCP while 2 kappa < log(success_high / success_low).

    Args:
      action: (N, 7) guarded actions (N, 3 suffice when no orientation term is on).
      success: (N,) bool.  centre: None or (N, 3).  start_penetration, contact_left, contact_right: (N,) bool;
      lift: (N,) rise (m); start_depth: (N,) penetration depth of the start pose (m, >= 0).
      Needed only when the weight that uses them is on.
    Returns:
      (N,) reward in the dtype of ``action``.
    """
    position = action[:, :3]
    if centre is None:
        centre = xp.asarray(BRICK_CENTRE, position.dtype)
    dist = xp.sqrt(xp.sum((position - centre) ** 2, axis=-1))
    s = xp.where(success, math.log(config.success_high), math.log(config.success_low))
    r = s - (dist - config.reward_l) ** 2 / (2 * config.reward_v) \
        - 0.5 * math.log(2 * math.pi * config.reward_v)
    outcome = {"reward_penetration": (start_penetration,), "reward_contact": (contact_left, contact_right),
               "reward_lift": (lift,), "reward_depth": (start_depth,)}
    for name, parts in outcome.items():
        if getattr(config, name) and any(p is None for p in parts):
            raise ValueError(f"GraspConfig.{name} = {getattr(config, name)} needs the attempt's outcome")
    if config.reward_tilt:
        if action.shape[1] < 5:
            raise ValueError(f"GraspConfig.reward_tilt = {config.reward_tilt} needs the hand's orientation")
        r = r + config.reward_tilt * (xp.cos(action[:, 3]) * xp.cos(action[:, 4]) - 1.0)
    as_r = lambda v: xp.asarray(v).astype(r.dtype)  # noqa: E731
    if config.reward_penetration:
        r = r - config.reward_penetration * as_r(start_penetration)
    if config.reward_depth:
        r = r - config.reward_depth * as_r(start_depth) / 0.01
    if config.reward_contact:
        r = r + config.reward_contact * (as_r(contact_left) + as_r(contact_right))
    if config.reward_lift:
        r = r + config.reward_lift * xp.clip(as_r(lift) / config.success_lift, 0.0, 1.0)
    return r.astype(position.dtype)


def expand_grasp3_np(x3, config: GraspConfig = GraspConfig(), xp=np):
    """(N, 3) (px, py, yaw) -> (N, 7) with the fixed grasp3 pz, roll, pitch and gap."""
    n = x3.shape[0]
    fixed = lambda v: xp.full((n,), v, x3.dtype)  # noqa: E731
    return xp.stack([x3[:, 0], x3[:, 1], fixed(config.grasp3_pz), fixed(config.grasp3_roll),
                     fixed(config.grasp3_pitch), x3[:, 2], fixed(config.grasp3_gap)], axis=-1)


def near_brick_actions(rng: np.random.Generator, n: int, radius: float = 0.01,
                       tilt: float = 0.3) -> np.ndarray:
    """Random actions near the brick (the agreement set of benchmarks/grasp_sim.py), float32 (n, 7).

    TCP uniform in the ball of ``radius`` around ``BRICK_CENTRE``; roll and pitch uniform in
    [-tilt, tilt]; yaw uniform in [-pi, pi]; gap uniform in [0, MAX_OPENING].
    """
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    r = radius * rng.uniform(size=(n, 1)) ** (1 / 3)
    pos = BRICK_CENTRE + r * direction
    rp = rng.uniform(-tilt, tilt, size=(n, 2))
    yaw = rng.uniform(-np.pi, np.pi, size=(n, 1))
    gap = rng.uniform(0.0, MAX_OPENING, size=(n, 1))
    return np.concatenate([pos, rp, yaw, gap], axis=1).astype(np.float32)


def check_contexts(c, num: int | None = None, *, values: bool = True) -> None:
    """Refuse bad brick poses with a one-line ValueError.

    Always: c must have shape (N, 3) (N = ``num`` when given; shapes are static, so this
    holds for traced contexts too).  With ``values`` (concrete contexts only): every finite
    row must lie in [CONTEXT_LOW, CONTEXT_HIGH] (compared in float32).  Non-finite rows are
    not refused: like non-finite actions, those attempts fail, flagged ``nonfinite``.
    """
    shape = tuple(np.shape(c))
    if len(shape) != 2 or shape[1] != 3 or (num is not None and shape[0] != num):
        want = f"({num}, 3)" if num is not None else "(N, 3)"
        raise ValueError(f"brick poses c = (x, y, yaw) must have shape {want} (one per action), "
                         f"got {shape}")
    if not values:
        return
    c = np.asarray(c, np.float32)
    finite = np.all(np.isfinite(c), axis=1)
    bad = finite & np.any((c < CONTEXT_LOW) | (c > CONTEXT_HIGH), axis=1)
    if np.any(bad):
        i = int(np.argmax(bad))
        pose = ", ".join(f"{v:.4g}" for v in c[i])
        raise ValueError(f"brick pose ({pose}) (row {i}) is outside the context range "
                         f"x in [0.55, 0.65], y in [-0.05, 0.05], yaw in [-pi, pi]")


def check_contexts_if_concrete(c, num: int | None = None) -> None:
    """``check_contexts`` with the values when c is concrete, the shape alone when c is a JAX
    tracer (inside jit or vmap, where values cannot raise)."""
    import jax  # only here: the model module itself needs no JAX

    try:
        values = np.asarray(c)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        check_contexts(c, num, values=False)
        return
    check_contexts(values, num)


def sanitize_contexts(c, xp=np):
    """Guard brick poses: a row with a non-finite entry -> ``DEFAULT_CONTEXT``.

    Returns (c_safe (N, 3), finite (N,) bool).  Finite poses are kept as given (no clipping:
    a pose outside the range is still a pose on the tray floor).
    """
    finite = xp.all(xp.isfinite(c), axis=-1)
    c = xp.where(finite[:, None], c, xp.asarray(DEFAULT_CONTEXT, c.dtype)[None])
    return c, finite


def _planar_shift(c, dtype, xp):
    """(c_xy - default_xy) in c's own dtype, then cast: exact (Sterbenz) for c_x in [0.3, 1.2]."""
    return (c[:, :2] - xp.asarray(DEFAULT_CONTEXT[:2], c.dtype)).astype(dtype)


def brick_start_qpos(c, settled_qpos, xp=np, dtype=None):
    """(N, 7) free-joint start poses of the brick at poses c (N, 3) = (x, y, yaw).

    The settled pose (p_s, q_s) of the default brick is moved by the planar rigid motion
    T(c) that takes the default pose (0.6, 0, 0) to c (the floor is flat, gravity vertical, so
    a moved settled pose is settled):

        p_xy = c_xy + Rz(yaw) (p_s,xy - (0.6, 0)),   p_z = p_s,z,
        q = (cos(yaw/2), 0, 0, sin(yaw/2)) (x) q_s   (Hamilton product).

    c_xy is formed as (0.6, 0) + (c_xy - (0.6, 0)), the difference taken in c's dtype, so
    c = DEFAULT_CONTEXT gives the settled pose bit for bit, in float32 and float64 alike.
    """
    dtype = dtype or c.dtype
    settled = xp.asarray(settled_qpos, dtype)
    home = xp.asarray(DEFAULT_CONTEXT[:2], dtype)
    shift = _planar_shift(c, dtype, xp)
    yaw = c[:, 2].astype(dtype)
    cos, sin = xp.cos(yaw), xp.sin(yaw)
    rel = settled[:2] - home
    px = (home[0] + shift[:, 0]) + (cos * rel[0] - sin * rel[1])
    py = (home[1] + shift[:, 1]) + (sin * rel[0] + cos * rel[1])
    pz = xp.broadcast_to(settled[2], px.shape)
    cw, sw = xp.cos(0.5 * yaw), xp.sin(0.5 * yaw)
    w, qx, qy, qz = settled[3], settled[4], settled[5], settled[6]
    quat = [cw * w - sw * qz, cw * qx - sw * qy, cw * qy + sw * qx, cw * qz + sw * w]
    return xp.stack([px, py, pz] + quat, axis=-1)


def brick_rest_centre(c, xp=np, dtype=None):
    """(N, 3) rest centre of the brick's body at poses c: ``BRICK_CENTRE`` moved to c_xy (mu_t)."""
    dtype = dtype or c.dtype
    shift = _planar_shift(c, dtype, xp)
    centre = xp.asarray(BRICK_CENTRE, dtype)
    return xp.stack([centre[0] + shift[:, 0], centre[1] + shift[:, 1],
                     xp.broadcast_to(centre[2], shift[:, 0].shape)], axis=-1)


def _wrap(angle, xp):
    return xp.mod(angle + np.pi, 2 * np.pi) - np.pi


def actions_at_pose(x, c, xp=np):
    """Move actions (N, 7) meant for the brick at its default pose with the brick to poses c.

    The planar rigid motion T(c) of ``brick_start_qpos`` applied to the hand: TCP
    p_xy -> c_xy + Rz(c_yaw) (p_xy - (0.6, 0)), p_z kept; orientation R -> Rz(c_yaw) R, which
    in the action's R = Rz(yaw) Ry(pitch) Rx(roll) is yaw -> wrap(yaw + c_yaw) into [-pi, pi)
    with roll and pitch kept; gap kept.  The physics is invariant under T(c) (flat infinite
    floor, vertical gravity, isotropic x-y mount), so a grasp that works at the default pose
    works at c (tests/test_grasp_pose.py).
    """
    yaw = c[:, 2]
    cos, sin = xp.cos(yaw), xp.sin(yaw)
    dx, dy = x[:, 0] - DEFAULT_CONTEXT[0], x[:, 1] - DEFAULT_CONTEXT[1]
    px = c[:, 0] + cos * dx - sin * dy
    py = c[:, 1] + sin * dx + cos * dy
    return xp.stack([px, py, x[:, 2], x[:, 3], x[:, 4], _wrap(x[:, 5] + yaw, xp), x[:, 6]],
                    axis=-1).astype(x.dtype)


def actions_at_default(x, c, xp=np):
    """The inverse of ``actions_at_pose``: world actions for the brick at c -> the same grasps
    relative to the brick at its default pose (e.g. yaw - c_yaw, the grasp's yaw on the brick)."""
    yaw = c[:, 2]
    cos, sin = xp.cos(yaw), xp.sin(yaw)
    dx, dy = x[:, 0] - c[:, 0], x[:, 1] - c[:, 1]
    px = DEFAULT_CONTEXT[0] + cos * dx + sin * dy
    py = DEFAULT_CONTEXT[1] - sin * dx + cos * dy
    return xp.stack([px, py, x[:, 2], x[:, 3], x[:, 4], _wrap(x[:, 5] - yaw, xp), x[:, 6]],
                    axis=-1).astype(x.dtype)
