"""Franka Panda reaching task: pure-JAX Denavit-Hartenberg kinematics, 12 discrete joint actions.

Source: `seeds/000` ("Double Deep Q-Network for Trajectory Generation of a Commercial 7DOF
Redundant Manipulator"), sections II and III.

Kinematics: Franka Emika's published modified (Craig) Denavit-Hartenberg parameters
(Franka Control Interface documentation, "Robot and interface specifications"): for joint i the
link transform is Rot_x(alpha_{i-1}) Trans_x(a_{i-1}) Rot_z(theta_i) Trans_z(d_i), followed by the
fixed flange transform Trans_z(0.107). At q = 0 the flange is at (0.088, 0, 0.926) m.

The task (paper section II and eq. 2):

    Observation, (9,) float32:  [0:6] joint angles q1..q6, rad   [6:9] target x, y, z, m, base frame
    Action, Discrete(12):       a = 2 i + s moves joint i (0-based, i < 6) by +omega (s = 0)
                                or -omega (s = 1); joint 7 is held at 0
    Reward (eq. 2):             +1 when the flange is within `tolerance_m` of the target (terminated),
                                -1 when a joint leaves the +-120 deg workspace (terminated; with
                                `leave_box = "block"` such a step is not taken instead),
                                -1 on timeout after `timeout_steps` steps (terminated, see below), else 0

The co-author's setting (docs/envs.md; every value from the co-author's code, github
d-corsi/Franka-DDQN; the paper gives none): 5 deg steps, 6 cm, 500 steps; joints 1-5 in a box
(`joint_low_deg`, `joint_high_deg`) and joint 6 held at 90 deg (low = high); out-of-box steps
blocked (`leave_box = "block"`: q unchanged, no failure); targets the reached point of a joint
vector on the 5 deg lattice of the box (`targets = "lattice"`); the first episode at the home pose
(`home_deg`), then the pose carried over (`start = "carry"`, the paper's text) or home again
(`"home"`, the code); the reached point the flange or, as in the code, frame 7's origin
(`reached_point = "frame7"`). The defaults below are the project's reading of the paper's text.

Modelling choices the paper leaves open (docs/envs.md):
  * omega = 1 deg per step: the flange then moves at most about 1.5 cm per step, so the 2 cm
    tolerance ball can be hit; the paper generalises over the step size without giving it.
  * Targets are flange positions of joint vectors inside the workspace, so every target is
    reachable. The joint vector is the current pose plus s * u, u uniform in +-`target_span_deg`
    on each joint, s ~ U(0, 1) per episode, clipped to the workspace; targets closer than
    `min_target_distance_m` to the flange are redrawn. The paper says only "random target
    positions"; drawing around the current pose keeps a carried-over pose meaningful, and the
    scale s gives a spread of reach distances, from a few steps to the whole span.
  * The arm is not reset between episodes, except after a workspace violation: that pose is
    infeasible, and the next episode starts from a random pose in the workspace (a supervisor
    bringing the arm back). Starting it from the pose clipped back onto the limit made a trap:
    a policy that steps out once steps out again from the same edge in every following
    one-step episode, and consecutive-episode evaluation counted nothing but those.
  * A timeout is a failure of the task, as in the paper: reward -1 and `terminated`, so the
    learner does not bootstrap past it. The observation has no clock, so this is not Markov, but
    it is the paper's MDP, and it is what makes dawdling and cycling between two poses cost
    value; with bootstrapping a greedy policy settled into such cycles (bench/panda_tune.py,
    docs/results.md). `timeout_terminates = False` makes it a truncation instead.
  * A step that leaves the workspace is a failure even if the flange is then within tolerance.
  * Actions outside [0, 12) are clipped into it.
  * `observation = "direction"` (not the paper's; default "joints") observes (19,): sin q1..q6,
    cos q1..q6, the target, then the unit vector from the flange to the target and the distance
    in tolerances (1 = on the success sphere). The kinematics are polynomials in sin and cos of
    the joints, which a small network may fit more easily than the raw angles; near the target
    the offset to it is a few hundredths of a metre, so the actions' values there would differ
    by little in an offset input, where the unit vector is as large at 3 cm as at 30 cm.
  * `observation = "jacobian"` (not the paper's) observes (25,): the "direction" 19, then for each
    of joints 1-6 the first-order change of the flange's distance to the target that a +omega step
    of that joint makes, in tolerances: -(u . dp/dq_i) omega / tolerance_m, u the unit vector to the
    target and dp/dq_i the flange's positional Jacobian column. It hands the learner the linearised
    kinematics, which the 64-wide network does not learn to 2 cm from sin and cos of the joints
    (docs/results.md, Panda); which joint to move, and how far it is to go, it still has
    to learn.
  * `action_mask(obs)` says which actions keep the arm in the workspace. With the agent's
    `dqn.action_mask` (not the paper's, whose agent may step out and fail, eq. 2) the agent
    chooses among those only, as a joint-limit guard in a robot's controller would; a violation
    then never happens.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from envs_mjx.core import Array, Discrete, EnvSpec, Key, State, pytree_dataclass, setting_ranges, start_state

# Modified DH rows (a_{i-1} m, d_i m, alpha_{i-1} rad) for joints 1..7, Franka FCI documentation.
PANDA_MDH = (
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -np.pi / 2),
    (0.0, 0.316, np.pi / 2),
    (0.0825, 0.0, np.pi / 2),
    (-0.0825, 0.384, -np.pi / 2),
    (0.0, 0.0, np.pi / 2),
    (0.088, 0.0, np.pi / 2),
)
FLANGE_D_M = 0.107
NUM_CONTROLLED = 6
TARGET_CANDIDATES = 8
# Joint angles accumulate float32 rounding over hundreds of 1-degree steps (about 2e-6 rad after
# 240); the workspace test allows this much before a pose counts as outside.
WORKSPACE_SLACK_RAD = 1e-4
# observation layout -> size
OBSERVATIONS = {"joints": 9, "direction": 19, "jacobian": 25}
# reached point -> its offset along frame 7's z axis, metres
REACHED_POINTS = {"flange": FLANGE_D_M, "frame7": 0.0}


def _cos_sin(angle: float) -> tuple[float, float]:
    """cos and sin of a constant DH twist, exact at multiples of pi/2 so that zero terms drop out."""
    return float(np.round(np.cos(angle), 12)), float(np.round(np.sin(angle), 12))


def _combine(x_coef: float, x: Array, y_coef: float, y: Array) -> Array:
    """x_coef * x + y_coef * y for constant coefficients, without the terms whose coefficient is 0."""
    terms = [v if c == 1.0 else c * v for c, v in ((x_coef, x), (y_coef, y)) if c != 0.0]
    return terms[0] if len(terms) == 1 else terms[0] + terms[1]


def _with_joint7(joints: Array) -> Array:
    """Joints 1-6 (..., 6) with joint 7, held at 0, appended: (..., 7)."""
    return jnp.concatenate([joints, jnp.zeros(joints.shape[:-1] + (1,), joints.dtype)], axis=-1)


def _chain(q: Array, offset_m: float = FLANGE_D_M) -> tuple[tuple[Array, Array, Array], Array,
                                                             list[tuple[Array, Array]]]:
    """The flange frame's axes (x, y, z) and origin, each (..., 3), and for each joint its
    rotation axis and a point on it, ((..., 3), (..., 3)) in a list of 7; see `flange_frame`.
    The origin is `offset_m` along frame 7's z axis (FLANGE_D_M: the flange; 0: frame 7's origin)."""
    q = jnp.asarray(q)
    eye = jnp.eye(3, dtype=q.dtype)
    shape = q.shape[:-1] + (3,)
    x, y, z = (jnp.broadcast_to(eye[k], shape) for k in range(3))
    p = jnp.zeros(shape, q.dtype)
    joints = []
    for i, (a, d, alpha) in enumerate(PANDA_MDH):
        ca, sa = _cos_sin(alpha)
        y_twisted, z = _combine(ca, y, sa, z), _combine(ca, z, -sa, y)  # after Rot_x(alpha)
        if a:
            p = p + a * x  # Trans_x(a): Rot_x leaves the x axis alone
        joints.append((z, p))  # joint i turns the rest of the arm about this z axis, through p
        if d:
            p = p + d * z  # Trans_z(d): Rot_z leaves the z axis alone
        ct, st = jnp.cos(q[..., i, None]), jnp.sin(q[..., i, None])
        x, y = ct * x + st * y_twisted, ct * y_twisted - st * x  # Rot_z(theta)
    return (x, y, z), (p + offset_m * z if offset_m else p), joints


def flange_frame(q: Array) -> tuple[tuple[Array, Array, Array], Array]:
    """Axes and origin of the flange frame in the base frame.

    q: (..., 7) joint angles, rad. Returns ((x, y, z), p), each (..., 3): the frame's unit axes
    (the columns of its rotation) and its origin, metres. Batched over leading axes.

    Each link transform Rot_x(alpha) Trans_x(a) Rot_z(theta) Trans_z(d) is applied to the axes
    directly rather than as a 4x4 matrix product: with the constant twists folded in, the chain
    is a few dozen multiply-adds and 14 sines and cosines, all element-wise, so XLA fuses a
    whole batch of chains into one loop, where batched 4x4 products are not fused on the CPU.
    """
    axes, p, _ = _chain(q)
    return axes, p


def joint_axes(q: Array, offset_m: float = FLANGE_D_M) -> tuple[Array, Array, Array]:
    """Each joint's rotation axis and a point on it, and the flange position, in the base frame.

    q: (..., 7) rad. Returns axes (..., 7, 3) (unit vectors), points (..., 7, 3) m and the flange
    position (..., 3) m, from one pass down the chain. Turning joint i turns everything beyond it
    rigidly about axes[i] through points[i], which gives the Jacobian and exact single-joint steps
    without further passes (`flange_jacobian`, `flange_after_steps`). `offset_m`: as in `_chain`.
    """
    _, flange, joints = _chain(q, offset_m)
    return (jnp.stack([k for k, _ in joints], axis=-2), jnp.stack([o for _, o in joints], axis=-2), flange)


def flange_jacobian(q: Array, offset_m: float = FLANGE_D_M) -> Array:
    """Positional Jacobian of the flange, dp/dq: q (..., 7) rad -> (..., 3, 7) m/rad. Column i is
    axes[i] x (flange - points[i]) (`joint_axes`), the velocity of a point turned about that axis.
    `offset_m`: as in `_chain`."""
    axes, points, flange = joint_axes(q, offset_m)
    return jnp.swapaxes(jnp.cross(axes, flange[..., None, :] - points), -1, -2)


def flange_after_steps(q: Array, angle: float, offset_m: float = FLANGE_D_M) -> Array:
    """Flange positions after turning one joint by +angle or -angle from q: q (..., 7) rad ->
    (..., 7, 2, 3) m, [..., i, 0] for +angle on joint i and [..., i, 1] for -angle. Exact (a
    rotation of the flange about the joint's axis, Rodrigues' formula), not first-order.
    `offset_m`: as in `_chain`."""
    axes, points, flange = joint_axes(q, offset_m)
    r = flange[..., None, :] - points  # (..., 7, 3), the flange seen from each joint
    along = axes * jnp.sum(axes * r, axis=-1, keepdims=True)
    across, turned = (r - along) * float(np.cos(angle)), jnp.cross(axes, r) * float(np.sin(angle))
    return (points + along + across)[..., None, :] + jnp.stack([turned, -turned], axis=-2)


def flange_transform(q: Array) -> Array:
    """Homogeneous transform of the flange in the base frame.

    q: (..., 7) joint angles, rad. Returns (..., 4, 4), metres. Batched over leading axes.
    """
    (x, y, z), p = flange_frame(q)
    top = jnp.stack([x, y, z, p], axis=-1)  # (..., 3, 4)
    bottom = jnp.broadcast_to(jnp.asarray([0.0, 0.0, 0.0, 1.0], top.dtype), top.shape[:-2] + (1, 4))
    return jnp.concatenate([top, bottom], axis=-2)


def forward_kinematics(q: Array, offset_m: float = FLANGE_D_M) -> Array:
    """Flange position in the base frame: q (..., 7) rad -> (..., 3) m; with `offset_m` = 0 the
    origin of frame 7 (no flange offset)."""
    return _chain(q, offset_m)[1]


@dataclasses.dataclass(frozen=True)
class PandaReachConfig:
    """Static settings of the reaching task (changing one recompiles). The defaults are the
    project's reading of the paper (module docstring); `experiments/panda_ddqn_paper.toml` sets
    the co-author's task (docs/envs.md)."""

    # Not a field: the range of each numeric setting, for envs_mjx.core.check_settings.
    RANGES = setting_ranges(positive="omega_deg tolerance_m timeout_steps workspace_deg target_span_deg",
                            non_negative="min_target_distance_m")

    omega_deg: float = 1.0  # joint increment per action, degrees
    tolerance_m: float = 0.02  # success radius around the target, metres
    timeout_steps: int = 200  # steps before a timeout (reward -1)
    timeout_terminates: bool = True  # a timeout ends the task as a failure (paper eq. 2); False: truncation
    workspace_deg: float = 120.0  # |q_i| limit on joints 1-6, degrees, unless joint_low_deg / joint_high_deg
    joint_low_deg: tuple = ()  # lower limits of joints 1-6, degrees (6 values); () = -workspace_deg each
    joint_high_deg: tuple = ()  # upper limits of joints 1-6, degrees (6 values); () = +workspace_deg each.
    #                             low = high holds a joint there (its two actions then move nothing
    #                             under leave_box = "block", and fail under "fail")
    leave_box: str = "fail"  # a step out of the joint box: "fail" (reward -1, terminated, eq. 2) or
    #                          "block" (not taken: q unchanged, the episode goes on)
    targets: str = "near"  # "near": flange of a joint vector near the current pose (module docstring);
    #                        "lattice": of a joint vector on the omega_deg lattice of the joint box
    home_deg: tuple = ()  # the pose of `reset`, joints 1-6, degrees (6 values); () = a random pose in the box
    start: str = "carry"  # next episode: "carry" (from the pose the last one ended in) or "home" (home_deg)
    reached_point: str = "flange"  # the point that reaches: "flange" (frame 7 + 0.107 m) or "frame7" (its origin)
    target_span_deg: float = 60.0  # targets = "near": largest target joint offset from the pose, degrees
    min_target_distance_m: float = 0.05  # targets start at least this far from the reached point, metres
    # "joints": q1..q6 and the target (paper, 9); "direction": sin q, cos q, target, the unit vector
    # from the flange to the target and its distance / tolerance_m (19); "jacobian": the "direction"
    # 19, then each joint's first-order distance change per +omega step / tolerance_m (25)
    observation: str = "joints"

    def __post_init__(self):
        if self.observation not in OBSERVATIONS:
            raise ValueError(f"panda_reach.observation = {self.observation!r}: "
                             f"must be one of {', '.join(OBSERVATIONS)}")
        for name, allowed in (("leave_box", ("fail", "block")), ("targets", ("near", "lattice")),
                              ("start", ("carry", "home")), ("reached_point", REACHED_POINTS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"panda_reach.{name} = {getattr(self, name)!r}: must be one of {', '.join(allowed)}")
        for name in ("joint_low_deg", "joint_high_deg", "home_deg"):
            value = getattr(self, name)  # TOML gives lists; a frozen config must hash
            if len(value) not in (0, NUM_CONTROLLED):
                raise ValueError(f"panda_reach.{name} = {list(value)}: must have {NUM_CONTROLLED} values (or none)")
            object.__setattr__(self, name, tuple(float(v) for v in value))
        low, high = self.box_deg
        if any(lo > hi for lo, hi in zip(low, high, strict=True)):
            raise ValueError(f"panda_reach.joint_low_deg = {list(low)}: must be <= joint_high_deg = {list(high)}")
        if self.start == "home" and not self.home_deg:
            raise ValueError('panda_reach.start = "home": needs home_deg (the home pose, joints 1-6, degrees)')
        inside = (lo - 1e-9 <= h <= hi + 1e-9 for h, lo, hi in zip(self.home_deg, low, high, strict=False))
        if self.home_deg and not all(inside):
            raise ValueError(f"panda_reach.home_deg = {list(self.home_deg)}: must lie in the joint box")

    @property
    def box_deg(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Lower and upper limits of joints 1-6, degrees, 6 each."""
        low = self.joint_low_deg or (-self.workspace_deg,) * NUM_CONTROLLED
        high = self.joint_high_deg or (self.workspace_deg,) * NUM_CONTROLLED
        return low, high


@pytree_dataclass
class ReachInfo:
    target: Array  # (3,) float32, metres, base frame
    steps: Array  # () int32, steps taken in this episode


@dataclasses.dataclass(frozen=True)
class PandaReach:
    """The paper's reaching task as a pure-JAX env; see the module docstring for the spec."""

    config: PandaReachConfig = PandaReachConfig()

    @property
    def success_criterion(self) -> str:
        """What a success is, in words for a one-line report (`jaxrl-robots train --eval`)."""
        return f"at {self.config.tolerance_m * 100:g} cm"

    @property
    def spec(self) -> EnvSpec:
        return EnvSpec(obs_shape=(OBSERVATIONS[self.config.observation],), action=Discrete(2 * NUM_CONTROLLED),
                       max_steps=self.config.timeout_steps)

    @property
    def _box_rad(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper limits of joints 1-6, rad, (6,) float64 each."""
        low, high = self.config.box_deg
        return np.deg2rad(np.asarray(low)), np.deg2rad(np.asarray(high))

    @property
    def _offset_m(self) -> float:
        """How far the reached point lies along frame 7's z axis, metres."""
        return REACHED_POINTS[self.config.reached_point]

    def reached(self, q: Array) -> Array:
        """The reached point (flange or frame-7 origin, `reached_point`) of poses q (..., 7) rad: (..., 3) m."""
        return forward_kinematics(q, self._offset_m)

    def target_candidates(self, key: Key, q: Array) -> Array:
        """`TARGET_CANDIDATES` joint vectors inside the joint box: (7,) -> (K, 7), joint 7 at 0.

        targets = "near": each is q + s * u, u uniform in +-target_span_deg on joints 1-6 and
        s ~ U(0, 1), clipped to the box; the scale s spreads reach distances from short to long.
        targets = "lattice": each joint uniform on the omega_deg lattice of its box, low + k omega
        (from the co-author's code; the paper gives none), so a pose on the lattice reaches it
        exactly in omega steps.
        """
        low, high = self._box_rad
        if self.config.targets == "lattice":
            low_deg, high_deg = (np.asarray(v) for v in self.config.box_deg)
            counts = np.floor((high_deg - low_deg) / self.config.omega_deg + 1e-6).astype(np.int32) + 1
            k = jax.random.randint(key, (TARGET_CANDIDATES, NUM_CONTROLLED), 0, counts)
            q6 = jnp.deg2rad(low_deg.astype(np.float32) + k.astype(jnp.float32) * np.float32(self.config.omega_deg))
        else:
            span = float(np.deg2rad(self.config.target_span_deg))
            key_scale, key_offset = jax.random.split(key)
            scale = jax.random.uniform(key_scale, (TARGET_CANDIDATES, 1))
            offset = jax.random.uniform(key_offset, (TARGET_CANDIDATES, NUM_CONTROLLED), minval=-span, maxval=span)
            q6 = jnp.clip(q[:NUM_CONTROLLED] + scale * offset, low, high)
        return jnp.concatenate([q6, jnp.zeros((TARGET_CANDIDATES, 1), q6.dtype)], axis=-1)

    def _draw_target(self, key: Key, q: Array, flange: Array | None = None) -> Array:
        """The reached point of the first candidate at least `min_target_distance_m` from the
        reached point at q (the last if none is), so an episode does not start solved: (7,) -> (3,) m.
        flange: (3,) the reached point at q, if already computed."""
        targets = self.reached(self.target_candidates(key, q))
        flange = self.reached(q) if flange is None else flange
        far = jnp.linalg.norm(targets - flange, axis=-1) >= self.config.min_target_distance_m
        first = jnp.where(jnp.any(far), jnp.argmax(far), TARGET_CANDIDATES - 1)
        return targets[first]

    def demonstration_policy(self):
        """A teacher for imitation pre-training (`jaxrl_robots.imitation`) that knows the kinematics:
        the one-step greedy controller, which takes the action whose joint increment brings the
        flange closest to the target (staying in the workspace). Batched: obs (N, 9) -> (N,) int32.
        It reaches about 99 % of this task's targets at 2 cm (docs/envs.md); the paper's learner
        has no such model, so this is a probe and an option, not the paper's method."""

        def policy(obs: Array) -> Array:
            joints, target = self.decode(obs)
            q = _with_joint7(joints)
            omega = float(np.deg2rad(self.config.omega_deg))
            reached = flange_after_steps(q, omega, self._offset_m).reshape(q.shape[:-1] + (14, 3))
            reached = reached[..., :2 * NUM_CONTROLLED, :]
            distance = jnp.linalg.norm(reached - target[:, None, :], axis=-1)  # (N, 12)
            return jnp.argmin(jnp.where(self._steps_outside(q), jnp.inf, distance), axis=-1).astype(jnp.int32)

        return policy

    def action_mask(self, obs: Array) -> Array:
        """Which actions keep the arm in the workspace: obs (..., obs size) -> (..., 12) bool; at
        least one of each joint's two is always allowed. `dqn.action_mask` limits the agent's
        choices to these (see the module docstring)."""
        joints, _ = self.decode(obs)
        return ~self._steps_outside(_with_joint7(joints))

    def _steps_outside(self, q: Array) -> Array:
        """Which of the 12 actions would take poses q (..., 7) out of the workspace: (..., 12) bool."""
        return self._outside(q[..., None, :] + self._increments())

    def _increments(self) -> Array:
        """(12, 7) float32: each action's joint increment."""
        return jax.vmap(lambda a: self._increment(a, jnp.float32))(jnp.arange(2 * NUM_CONTROLLED))

    def _observe(self, q: Array, target: Array, flange: Array) -> Array:
        """(7,) pose, (3,) target and (3,) flange position -> (obs size,) float32."""
        q6 = q[:NUM_CONTROLLED]
        parts = [q6] if self.config.observation == "joints" else [jnp.sin(q6), jnp.cos(q6)]
        parts.append(target)
        parts.extend(self._offset_features(target - flange, q))
        return jnp.concatenate(parts).astype(jnp.float32)

    def _offset_features(self, offset: Array, q: Array) -> list[Array]:
        """The observation's features of the target minus the flange position (..., 3) m at poses q
        (..., 7): none ("joints"), or its direction (..., 3) and its length in tolerances (..., 1)
        ("direction"), then ("jacobian") each joint's first-order distance change per +omega step in
        tolerances (..., 6)."""
        if self.config.observation == "joints":
            return []
        length = jnp.linalg.norm(offset, axis=-1, keepdims=True)
        unit = offset / jnp.maximum(length, 1e-6)
        features = [unit, length / self.config.tolerance_m]
        if self.config.observation == "jacobian":
            jacobian = flange_jacobian(q, self._offset_m)  # (..., 3, 7)
            scale = float(np.deg2rad(self.config.omega_deg)) / self.config.tolerance_m
            features.append(-scale * jnp.einsum("...k,...kj->...j", unit, jacobian[..., :NUM_CONTROLLED]))
        return features

    def decode(self, obs: Array) -> tuple[Array, Array]:
        """Joint angles (..., 6) rad and target (..., 3) m of observations (..., obs size)."""
        if self.config.observation == "joints":
            return obs[..., :NUM_CONTROLLED], obs[..., NUM_CONTROLLED:]
        angles = jnp.arctan2(obs[..., :NUM_CONTROLLED], obs[..., NUM_CONTROLLED:2 * NUM_CONTROLLED])
        return angles, obs[..., 2 * NUM_CONTROLLED:2 * NUM_CONTROLLED + 3]

    def achieved_goal(self, obs: Array) -> Array:
        """The flange position (..., 3) m that observations (..., obs size) have reached: the goal
        they would have succeeded at (hindsight relabelling, `jaxrl_robots.hindsight`)."""
        joints, _ = self.decode(obs)
        return self.reached(_with_joint7(joints))

    def with_goal(self, obs: Array, target: Array, flange: Array | None = None) -> Array:
        """Observations (..., obs size) with their target replaced by `target` (..., 3) m; `flange`
        (..., 3) m is their `achieved_goal`, computed here when not given."""
        start = 0 if self.config.observation == "joints" else NUM_CONTROLLED
        q = _with_joint7(self.decode(obs)[0])
        flange = self.reached(q) if flange is None else flange
        parts = [obs[..., :start + NUM_CONTROLLED], target, *self._offset_features(target - flange, q)]
        return jnp.concatenate(parts, axis=-1).astype(obs.dtype)

    def relabel(self, batch, target: Array):
        """Transitions (a `jaxrl_robots.replay.Transition`, leaves (N, ...)) as if their target had
        been `target` (N, 3) m: eq. 2 again for that target. A step whose flange ends within the
        tolerance of it succeeds (+1, terminated) unless it left the workspace; a step that
        succeeded at the original target but not at this one earns 0 and goes on; failures that do
        not depend on the target (a workspace violation, a timeout) keep their reward and ending."""
        joints, _ = self.decode(batch.obs_t)
        flange = self.achieved_goal(batch.obs_t)
        distance = jnp.linalg.norm(flange - target, axis=-1)
        reached = (distance <= self.config.tolerance_m) & ~self._outside(joints)
        was_success = batch.reward_t > 0.0
        reward = jnp.where(reached, 1.0, jnp.where(was_success, 0.0, batch.reward_t))
        discount = jnp.where(reached, 0.0, jnp.where(was_success, 1.0, batch.discount_t))
        return dataclasses.replace(batch, obs_tm1=self.with_goal(batch.obs_tm1, target),
                                   obs_t=self.with_goal(batch.obs_t, target, flange),
                                   reward_t=reward.astype(batch.reward_t.dtype),
                                   discount_t=discount.astype(batch.discount_t.dtype))

    def _start(self, key: Key, q: Array) -> State:
        key_target, key_next = jax.random.split(key)
        flange = self.reached(q)
        target = self._draw_target(key_target, q, flange)
        obs = self._observe(q, target, flange)
        zero = jnp.zeros((), jnp.float32)
        info = ReachInfo(target=target, steps=jnp.zeros((), jnp.int32))
        metrics = {"success": zero, "distance_m": jnp.linalg.norm(flange - target)}
        return start_state(obs, q, info, metrics, key_next)

    def _random_pose(self, key: Key) -> Array:
        low, high = self._box_rad
        q6 = jax.random.uniform(key, (NUM_CONTROLLED,), minval=low, maxval=high)
        return jnp.concatenate([q6, jnp.zeros((1,))])

    def _home_pose(self) -> Array:
        """(7,) float32: home_deg in rad, joint 7 at 0."""
        return jnp.asarray(np.deg2rad(np.asarray(self.config.home_deg + (0.0,))), jnp.float32)

    def reset(self, key: Key) -> State:
        """The home pose (`home_deg`), or a random pose in the joint box, and a target. Per-example."""
        key_pose, key_start = jax.random.split(key)
        q = self._home_pose() if self.config.home_deg else self._random_pose(key_pose)
        return self._start(key_start, q)

    def reset_from(self, state: State, key: Key) -> State:
        """Next episode: start = "home" from the home pose; "carry" from the pose the last one
        ended in, or from a random pose if that one left the workspace (see the module docstring)."""
        key_pose, key_start = jax.random.split(key)
        if self.config.start == "home":
            return self._start(key_start, self._home_pose())
        left = self._outside(state.physics)
        q = jnp.where(left, self._random_pose(key_pose), state.physics)
        return self._start(key_start, q)

    def _increment(self, action: Array, dtype) -> Array:
        """The joint increment (7,) of an action: +-omega on joint action // 2. Out-of-range actions
        are clipped into [0, 12), so they never move joint 7."""
        omega = float(np.deg2rad(self.config.omega_deg))
        action = jnp.clip(action, 0, 2 * NUM_CONTROLLED - 1)
        sign = 1.0 - 2.0 * (action % 2)
        return omega * sign * jax.nn.one_hot(action // 2, 7, dtype=dtype)

    def _outside(self, q: Array) -> Array:
        """Whether poses q (..., 7) have left the joint box (joints 1-6, float32 slack allowed): (...,) bool."""
        low, high = self._box_rad
        q6 = q[..., :NUM_CONTROLLED]
        return jnp.any((q6 < low - WORKSPACE_SLACK_RAD) | (q6 > high + WORKSPACE_SLACK_RAD), axis=-1)

    def step(self, state: State, action: Array) -> State:
        """Apply one joint increment. action: () int32 in [0, 12). Per-example."""
        q = state.physics + self._increment(action, state.physics.dtype)
        if self.config.leave_box == "block":  # the step is not taken; nothing fails
            q = jnp.where(self._outside(q), state.physics, q)
            left = jnp.zeros((), bool)
        else:
            left = self._outside(q)
        steps = state.info.steps + 1
        flange = self.reached(q)
        distance = jnp.linalg.norm(flange - state.info.target)
        reached = (distance <= self.config.tolerance_m) & ~left  # a pose outside the workspace never counts
        timeout = (steps >= self.config.timeout_steps) & ~(reached | left)
        if self.config.timeout_terminates:
            terminated, truncated = reached | left | timeout, jnp.zeros((), bool)
        else:
            terminated, truncated = reached | left, timeout
        reward = jnp.where(reached, 1.0, jnp.where(left | timeout, -1.0, 0.0)).astype(jnp.float32)
        obs = self._observe(q, state.info.target, flange)
        return dataclasses.replace(
            state,
            obs=obs,
            reward=reward,
            terminated=terminated,
            truncated=truncated,
            final_obs=obs,
            physics=q,
            info=ReachInfo(target=state.info.target, steps=steps),
            metrics={"success": reached.astype(jnp.float32), "distance_m": distance},
        )
