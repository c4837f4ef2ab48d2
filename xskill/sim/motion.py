"""A scripted operator's motion primitives: closed-loop end-effector moves through IK.

Each primitive is a generator yielding one `Command` per control step. The operator keeps a
reference pose that advances towards the goal no faster than the damped joints follow; the
joint target sent each step is the IK solution for that reference (in free space corrected by
the measured end-effector error), leading by the velocity the joint damping absorbs. Free-space
transits swing in joint space after a collision check against the kitchen as it stands.
"""

import itertools
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import mujoco
import numpy as np

from xskill.sim.ik import N_ARM_JOINTS, ArmIK, rotation_error
from xskill.sim.kitchen import CONTROL_TIMESTEP, END_EFFECTOR_SITE, ROBOT_ROOT_BODY, KitchenEnv

GRIPPER_OPEN = 0.04
GRIPPER_CLOSED = 0.0
ANGULAR_SPEED = 1.5  # rad/s of the reference orientation
FEEDBACK_GAIN = 0.6  # share of the measured position error added to the next target
MAX_FEEDBACK = 0.02  # m
MIN_PACE = 0.2  # the reference always creeps on: a blocked hand is caught as "stuck", not frozen
MAX_PUSH_LEAD = 0.06  # m a push's reference may run ahead of the hand
REANCHOR_DISTANCE = 0.02  # m of lag beyond which a new move starts from the measured hand
# With the damping lead in the command, a grasped handle's lag is the pull force (arm
# stiffness times lag): capped to what the fingers' friction holds.
GRASP_MAX_LAG = 0.02
MAX_LAG = 0.04  # m of reference-to-hand distance at which a move's reference stops advancing
# Null-space target of the IK: the middle of the shapes the arm takes at the kitchen's handles
# (upper arm leaning left, elbow up), so redundant motion keeps one consistent arm shape.
REST_POSTURE = np.array([-1.2, -1.1, 1.5, -2.2, 0.0, 1.7, 1.1])
# Joint motion per control step the damped joints follow closely (0.8 rad/s shoulder and
# elbow, 1.5 rad/s wrist); a Cartesian reference is slowed where the IK asks for more.
JOINT_STEP_LIMIT = np.array([0.8, 0.8, 0.8, 0.8, 1.5, 1.5, 1.5]) * CONTROL_TIMESTEP
# Hand poses (position, pitch) of the postures a transit may pass through when the direct
# swing would hit something: out in front of the kitchen, clear of doors, knobs and kettle;
# one central, one low on the left before the microwave.
CLEAR_HANDS = ((np.array([-0.3, 0.3, 2.15]), 0.0), (np.array([-0.58, 0.2, 1.95]), -0.6))
# Free-space swings run the joints at their limit (0.87 rad/s at full torque for joints 1-4):
# a lag there costs nothing, the next approach starts from the measured hand.
TRANSIT_JOINT_STEP = np.array([0.9, 0.9, 0.9, 0.9, 1.8, 1.8, 1.8]) * CONTROL_TIMESTEP
ARRIVAL_TOLERANCE = 0.012  # m
PLAN_STEPS = 12  # straight-line steps of a transit's posture planning
EXTRA_VIAS = 8  # wider-spread via postures tried after backing out of a cabinet
SWEEP_SAMPLES = 10  # postures checked per joint-space segment
SWEEP_CLEARANCE = 0.005  # m
FRONT_Y = 0.30  # transits cross in front of this plane: open doors stand out up to y ~0.33

# Gripper pointing forward (+y) with horizontal fingers: the arm's pose at the standard start.
# Columns: end-effector x (world up), y (finger opening, world x), z (approach, world +y).
FORWARD = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


def axis_rotation(axis: Sequence[float], angle: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64)
    quat, matrix = np.empty(4), np.empty(9)
    mujoco.mju_axisAngle2Quat(quat, axis / np.linalg.norm(axis), angle)
    mujoco.mju_quat2Mat(matrix, quat)
    return matrix.reshape(3, 3)


def gripper_rotation(yaw: float = 0.0, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """FORWARD turned by `yaw` about world z, tilted by `pitch` (negative: pointing down) and
    rolled by `roll` about its own approach axis."""
    return (
        axis_rotation((0, 0, 1), yaw) @ FORWARD @ axis_rotation((0, 1, 0), pitch)
        @ axis_rotation((0, 0, 1), roll)
    )


def slerp(start: np.ndarray, end: np.ndarray, fraction: float) -> np.ndarray:
    turn = rotation_error(end, start)
    angle = np.linalg.norm(turn)
    if angle < 1e-9:
        return end.copy()
    return axis_rotation(turn, angle * fraction) @ start


def ease(fraction: float, ramp: float = 0.2) -> float:
    """Trapezoidal velocity profile: start and stop gently, cruise in between (a hand moving
    at the joints' speed limit most of the way instead of only at mid-path)."""
    cruise = 1.0 / (1.0 - ramp)
    if fraction < ramp:
        return 0.5 * cruise * fraction * fraction / ramp
    if fraction <= 1.0 - ramp:
        return 0.5 * cruise * ramp + cruise * (fraction - ramp)
    return 1.0 - 0.5 * cruise * (1.0 - fraction) ** 2 / ramp


class Command(NamedTuple):
    action: np.ndarray  # the 9 joint-position targets sent to KitchenEnv.step
    phase: str
    remaining: float  # progress measure of the current motion: shrinks while it advances
    motion: int  # counts the primitive motions performed, so progress is judged per motion


@dataclass(frozen=True)
class TeleopVariation:
    """How much one demonstration differs from another, like different takes of an operator."""

    speed_range: tuple[float, float] = (0.8, 1.2)  # factor on every speed, drawn per sub-task
    waypoint_noise: float = 0.01  # m, std of free-space waypoint offsets
    contact_noise: float = 0.003  # m, std of offsets of grasp and contact points
    pause_probability: float = 0.15  # chance of a short hesitation between phases
    pause_steps: tuple[int, int] = (1, 4)
    approach_spread: float = 0.05  # m, spread of the transit via points (different paths)
    # rad, std of a slowly varying offset added to the executed arm targets but not recorded
    # (DART: the logged action is the operator's correction back from a perturbed state)
    action_noise: float = 0.0
    action_noise_phases: tuple[str, ...] = ("reach",)  # the kinds of phase it acts in; it fades in the rest

    @classmethod
    def none(cls) -> "TeleopVariation":
        return cls((1.0, 1.0), 0.0, 0.0, 0.0, (0, 0), 0.0, 0.0)


class Operator:
    """Drives a KitchenEnv's arm with closed-loop Cartesian primitives."""

    def __init__(self, env: KitchenEnv, rng: np.random.Generator, variation: TeleopVariation):
        self.model = env.model
        self.data = env.data
        self.rng = rng
        self.variation = variation
        self.ik = ArmIK(env.model, rest_posture=REST_POSTURE)
        self.speed_scale = 1.0
        self.arm_target = self.data.qpos[:N_ARM_JOINTS].copy()
        self.start_posture = self.arm_target.copy()
        self._previous_target = self.arm_target.copy()
        # Seconds of velocity by which a target must lead to overcome the joint damping: the
        # servo's torque kp * (target - q) has to supply damping * velocity while moving.
        self._damping_lead = self.model.dof_damping[:N_ARM_JOINTS] / self.model.actuator_gainprm[:N_ARM_JOINTS, 0]
        self.gripper = float(self.data.qpos[7])
        self.reference_position, self.reference_rotation = self.ee_pose()
        self.exit_offset = np.zeros(3)  # how the next transit leaves the object just handled
        self.motions = 0
        self._clear_postures = [self.ik.solve(REST_POSTURE, hand, gripper_rotation(pitch=pitch), iterations=80)
                                for hand, pitch in CLEAR_HANDS]
        self._probe = mujoco.MjData(self.model)  # scratch state for collision checks
        self._robot_bodies = {body for body in range(self.model.nbody) if is_robot_body(self.model, body)}
        self._ee_site = self.model.site(END_EFFECTOR_SITE).id

    # --- sensing -------------------------------------------------------------------------
    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        site = self.model.site(END_EFFECTOR_SITE).id
        return self.data.site_xpos[site].copy(), self.data.site_xmat[site].reshape(3, 3).copy()

    def ee_position(self) -> np.ndarray:
        return self.data.site_xpos[self._ee_site].copy()

    def site(self, name: str) -> np.ndarray:
        return self.data.site_xpos[self.model.site(name).id].copy()

    def body_frame(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        body = self.model.body(name).id
        return self.data.xpos[body].copy(), self.data.xmat[body].reshape(3, 3).copy()

    def joint(self, name: str) -> float:
        return float(self.data.qpos[self.model.joint(name).qposadr[0]])

    # --- variation -----------------------------------------------------------------------
    def jitter(self, point: np.ndarray, contact: bool = False) -> np.ndarray:
        std = self.variation.contact_noise if contact else self.variation.waypoint_noise
        return np.asarray(point, dtype=np.float64) + self.rng.normal(0.0, std, size=3) * (std > 0)

    def vary(self, low: float, high: float) -> float:
        """A task parameter an operator would not repeat exactly (e.g. how far to open)."""
        if self.variation.waypoint_noise == 0:
            return 0.5 * (low + high)
        return float(self.rng.uniform(low, high))

    # --- primitives ----------------------------------------------------------------------
    def move(self, phase: str, waypoints: Sequence[np.ndarray], rotation: np.ndarray, speed: float,
             tolerance: float = 0.01, max_settle: int = 12, joint_step: np.ndarray = JOINT_STEP_LIMIT) -> Iterator[Command]:
        """Glide the reference through `waypoints` (polyline) while turning to `rotation`,
        no joint moving more than `joint_step` per step."""
        self.motions += 1
        if np.linalg.norm(self.reference_position - self.ee_position()) > REANCHOR_DISTANCE:
            # Blocked by a contact (e.g. a switch at its end stop): start from the hand.
            self.reference_position = self.ee_position()
        points = [self.reference_position] + [np.asarray(p, dtype=np.float64) for p in waypoints]
        lengths = [float(np.linalg.norm(b - a)) for a, b in zip(points[:-1], points[1:], strict=True)]
        total = sum(lengths)
        start_rotation = self.reference_rotation
        turn = float(np.linalg.norm(rotation_error(rotation, start_rotation)))
        scale = self.speed_scale
        steps = max(1, math.ceil(max(total / (speed * scale), turn / (ANGULAR_SPEED * scale)) / CONTROL_TIMESTEP))
        goal = points[-1]
        progress = 0.0
        while progress < 1.0:
            wanted = min(1.0, progress + self._pace() / steps)
            fraction = ease(wanted)
            taken = self._step_reference(point_along(points, lengths, fraction * total),
                                         slerp(start_rotation, rotation, fraction), joint_step=joint_step)
            progress += (wanted - progress) * taken
            # Progress is along the path (a detour first moves away from the goal).
            yield self.command(phase, (1.0 - ease(progress)) * total + self._lag())
        for _ in range(max_settle):
            error = float(np.linalg.norm(self.ee_position() - goal))
            if error < tolerance:
                break
            self._step_reference(self.reference_position, self.reference_rotation)
            yield self.command(phase, error)

    def follow(self, phase: str, goal: Callable[[], tuple[np.ndarray, np.ndarray]],
               until: Callable[[], bool], remaining: Callable[[], float],
               speed: float, compliant: bool = False, max_lag: float = GRASP_MAX_LAG) -> Iterator[Command]:
        """Chase a goal pose that is recomputed from the scene each step (e.g. a door's arc).

        `compliant` (pulling a grasped handle): wait while the hand lags by up to `max_lag`
        and apply no error correction, so the pull force stays within what the grip holds.
        Otherwise (pushing, twisting) the hand is held firmly to its path."""
        self.motions += 1
        step_length = speed * self.speed_scale * CONTROL_TIMESTEP
        step_angle = ANGULAR_SPEED * self.speed_scale * CONTROL_TIMESTEP
        while not until():
            goal_position, goal_rotation = goal()
            offset = goal_position - self.reference_position
            distance = float(np.linalg.norm(offset))
            allowed = step_length * (self._pace(max_lag) if compliant else 1.0)
            if distance > allowed:
                offset *= allowed / distance
            if not compliant:
                # A push presses at most MAX_PUSH_LEAD beyond the hand: firm, never runaway.
                ahead = self.reference_position + offset - self.ee_position()
                if np.linalg.norm(ahead) > MAX_PUSH_LEAD:
                    offset = self.ee_position() + ahead * (MAX_PUSH_LEAD / np.linalg.norm(ahead)) - self.reference_position
            turn = float(np.linalg.norm(rotation_error(goal_rotation, self.reference_rotation)))
            fraction = 1.0 if turn <= step_angle else step_angle / turn
            self._step_reference(self.reference_position + offset,
                                 slerp(self.reference_rotation, goal_rotation, fraction), feedback=not compliant)
            yield self.command(phase, remaining())

    def grip(self, phase: str, opening: float, steps: int = 4) -> Iterator[Command]:
        self.motions += 1
        self.gripper = opening
        for left in range(steps, 0, -1):
            self._step_reference(self.reference_position, self.reference_rotation)
            yield self.command(phase, float(left))

    def hesitate(self, phase: str) -> Iterator[Command]:
        """Sometimes hold still for a moment, as operators do between motions."""
        self.motions += 1
        if self.rng.random() >= self.variation.pause_probability:
            return
        low, high = self.variation.pause_steps
        for left in range(int(self.rng.integers(low, high + 1)), 0, -1):
            self._step_reference(self.reference_position, self.reference_rotation)
            yield self.command(phase, float(left))

    def transit(self, phase: str, position: np.ndarray, rotation: np.ndarray, speed: float,
                gripper: float) -> Iterator[Command]:
        """Free-space move to a pre-pose, leaving the last object along `exit_offset`.

        The arm's damped joints make joint travel, not distance, the cost of a transit, so
        the hand swings there in joint space (each joint on a straight line, through a
        randomly spread via posture) when the swept arm keeps clear of the kitchen as it stands
        (open doors, the moved kettle). Otherwise the hand backs out in front of the cabinets
        (y ~FRONT_Y) and looks for a clear swing from there, and failing that goes by Cartesian
        waypoints: across in front of the cabinets and in."""
        self.gripper = gripper  # set on the way: fingers must be ready before the approach
        spread = self.variation.approach_spread
        if np.any(self.exit_offset):
            exit_point = self.reference_position + self.exit_offset
            self.exit_offset = np.zeros(3)
            yield from self.move(phase, [exit_point], self.reference_rotation, speed, tolerance=0.03, max_settle=0,
                                 joint_step=TRANSIT_JOINT_STEP)
        start = self.reference_position
        path = self._clear_swing(position, rotation)
        if path is None:
            front_y = FRONT_Y - self.rng.uniform(0.0, spread)
            if start[1] > front_y:
                # Deep among the cabinets with every swing blocked (both upper doors open, say):
                # back out in front of them and look for a swing from there.
                yield from self.move(phase, [np.array([start[0], front_y, start[2]])], self.reference_rotation, speed,
                                     tolerance=0.02, max_settle=0)
                path = self._clear_swing(position, rotation, extra_vias=EXTRA_VIAS)
        if path is not None:
            yield from self._joint_move(phase, path)
            yield from self._arrive(phase, position, rotation, speed)
            return
        lateral = self.rng.normal(0.0, spread / 2, size=2)
        cross = np.array([position[0] + lateral[0], min(front_y, position[1]), position[2] + lateral[1]])
        yield from self.move(phase, [cross, position], rotation, speed, tolerance=0.02)

    def _clear_swing(self, position: np.ndarray, rotation: np.ndarray, extra_vias: int = 0) -> list[np.ndarray] | None:
        """Joint postures of a swing to the pose that keeps the arm clear of the kitchen: direct
        (by a randomly spread via posture), by way of the start posture (out from under an open
        door, say), or by way of a posture with the hand out in front; None if all collide.

        The goal posture is planned from the start posture, whatever the arm's shape after the
        last task: from there every first sub-task succeeds, while a posture inherited from a
        previous task can end up in a shape that cannot finish the next."""
        goal = self._plan_posture(self.start_posture, position, rotation)
        if goal is not None:
            spread = self.variation.approach_spread

            def via(scale: float) -> np.ndarray:
                return 0.5 * (self.arm_target + goal) + self.rng.normal(0.0, scale * spread, size=N_ARM_JOINTS)

            # The wider vias are drawn only when asked for and needed: unblocked transits use the
            # random stream as they always did.
            paths = itertools.chain([[via(1.0), goal], [self.start_posture, goal]],
                                    ([via(4.0), goal] for _ in range(extra_vias)))
            for path in paths:
                if not self._sweep_collides(path):
                    return path
        for clear in self._clear_postures:
            goal = self._plan_posture(clear, position, rotation)
            if goal is not None and not self._sweep_collides([clear, goal]):
                return [clear, goal]
        return None

    def _arrive(self, phase: str, position: np.ndarray, rotation: np.ndarray, speed: float) -> Iterator[Command]:
        """Let a swinging, lagging arm settle at the pre-pose: the approach that follows is a
        straight line from wherever the hand is, and must not start beside the handle."""
        yield from self.move(phase, [position], rotation, speed, tolerance=ARRIVAL_TOLERANCE, max_settle=8)

    def _plan_posture(self, start: np.ndarray, position: np.ndarray, rotation: np.ndarray) -> np.ndarray | None:
        """Joint angles at the pose, reached from posture `start` by following the straight
        hand path in thought (so the arm keeps its shape); None when out of reach."""
        q = start.copy()
        start_position, start_rotation = self.ik.forward(q)
        for fraction in np.linspace(0.0, 1.0, PLAN_STEPS)[1:]:
            q = self.ik.solve(q, start_position + (position - start_position) * fraction,
                              slerp(start_rotation, rotation, fraction))
        for _ in range(4):
            q = self.ik.solve(q, position, rotation)
        reached, _ = self.ik.forward(q)
        return q if np.linalg.norm(reached - position) < 0.005 else None

    def _sweep_collides(self, postures: Sequence[np.ndarray]) -> bool:
        """Whether the arm, moved through `postures` in joint space, would come within
        SWEEP_CLEARANCE of anything in the kitchen as it stands now (doors open or not)."""
        self._probe.qpos[:] = self.data.qpos
        touching = self._touching(self.arm_target)  # leaving the object just handled is fine
        joints = [self.arm_target] + list(postures)
        for start, end in zip(joints[:-1], joints[1:], strict=True):
            for fraction in np.linspace(0.0, 1.0, SWEEP_SAMPLES)[1:]:
                if self._touching(start + (end - start) * fraction) - touching:
                    return True
        return False

    def _touching(self, arm_qpos: np.ndarray) -> set[tuple[int, int]]:
        """(robot body, other body) pairs within SWEEP_CLEARANCE with the arm at `arm_qpos`."""
        probe = self._probe
        probe.qpos[:N_ARM_JOINTS] = arm_qpos
        mujoco.mj_kinematics(self.model, probe)
        mujoco.mj_collision(self.model, probe)
        pairs = set()
        for contact in probe.contact[: probe.ncon]:
            body_a, body_b = self.model.geom_bodyid[contact.geom1], self.model.geom_bodyid[contact.geom2]
            if (body_a in self._robot_bodies) != (body_b in self._robot_bodies) and contact.dist < SWEEP_CLEARANCE:
                pairs.add((body_a, body_b) if body_a in self._robot_bodies else (body_b, body_a))
        return pairs

    def _joint_move(self, phase: str, postures: Sequence[np.ndarray]) -> Iterator[Command]:
        """Joint-space move through `postures`, each joint at most at its speed limit."""
        for posture in postures:
            self.motions += 1
            start = self.arm_target.copy()
            travel = float(np.max(np.abs(posture - start)))
            duration = float(np.max(np.abs(posture - start) / (TRANSIT_JOINT_STEP * self.speed_scale)))
            steps = max(1, math.ceil(duration / 0.8))  # 0.8: the profile's mean speed
            for step in range(1, steps + 1):
                fraction = ease(step / steps)
                target = start + (posture - start) * fraction
                self._previous_target, self.arm_target = self.arm_target, target
                self.reference_position, self.reference_rotation = self.ik.forward(target)
                yield self.command(phase, (1.0 - fraction) * travel + self._lag())

    def _lag(self) -> float:
        return float(np.linalg.norm(self.reference_position - self.ee_position()))

    def _pace(self, max_lag: float = MAX_LAG) -> float:
        """Share of the nominal speed to advance the reference by: an operator slows down and
        waits when the hand lags behind (the arm's joints are heavily damped)."""
        return max(MIN_PACE, 1.0 - self._lag() / max_lag)

    def _step_reference(self, position: np.ndarray, rotation: np.ndarray, feedback: bool = True,
                        joint_step: np.ndarray = JOINT_STEP_LIMIT) -> float:
        """Advance the reference towards (position, rotation) as far as the joints can follow
        within one step, and solve the joint target for it. Returns the fraction taken.

        The arm's joints are heavily damped: asking for more joint speed than they deliver
        makes the hand lag off the path, so stretched poses are passed slowly instead."""
        start_position, start_rotation = self.reference_position, self.reference_rotation
        target = self._solve(position, rotation, feedback)
        ratio = float(np.max(np.abs(target - self.arm_target) / joint_step))
        fraction = 1.0
        if ratio > 1.0:
            fraction = 1.0 / ratio
            position = start_position + (position - start_position) * fraction
            rotation = slerp(start_rotation, rotation, fraction)
            target = self._solve(position, rotation, feedback)
        self.reference_position, self.reference_rotation = position, rotation
        self._previous_target, self.arm_target = self.arm_target, target
        return fraction

    def _solve(self, position: np.ndarray, rotation: np.ndarray, feedback: bool) -> np.ndarray:
        """IK target for the reference, corrected by the measured hand error in free space.

        In contact the correction is left out: there the error is the contact force, and
        adding it would only squeeze harder."""
        if feedback:
            measured = self.ee_position()
            position = position + np.clip(FEEDBACK_GAIN * (position - measured), -MAX_FEEDBACK, MAX_FEEDBACK)
        return self.ik.solve(self.arm_target, position, rotation)

    def command(self, phase: str, remaining: float) -> Command:
        """The action for the current joint target, leading by the velocity the joint damping
        eats, so that the servo error left is what contacts push back with."""
        velocity = (self.arm_target - self._previous_target) / CONTROL_TIMESTEP
        arm = self.arm_target + self._damping_lead * velocity
        return Command(np.concatenate([arm, [self.gripper, self.gripper]]), phase, remaining, self.motions)


def point_along(points: list[np.ndarray], lengths: list[float], distance: float) -> np.ndarray:
    for start, end, length in zip(points[:-1], points[1:], lengths, strict=True):
        if distance <= length and length > 0:
            return start + (end - start) * (distance / length)
        distance -= length
    return points[-1].copy()


def is_robot_body(model: mujoco.MjModel, body: int) -> bool:
    """Whether `body` is panda0_link0 or one of its descendants."""
    root = model.body(ROBOT_ROOT_BODY).id
    while body > 0:
        if body == root:
            return True
        body = model.body_parentid[body]
    return False
