"""Scripted sub-task plans: waypoints relative to the object sites, read when a plan starts
or, while manipulating, every step (door arcs, knob turns follow the object's actual state).

Grasp geometry: the end-effector site sits among the finger pads (they span -3..+5 cm along
the approach axis, the palm starts 3.7 cm behind it), so a grasped handle sits ~1 cm ahead of
the site. Orientations stay in the arm family of the standard start pose (upper arm leaning
left, elbow up): low targets are reached with the gripper pitched down, high ones level.
"""

from collections.abc import Callable, Iterator

import numpy as np

from xskill.sim.motion import GRIPPER_CLOSED, GRIPPER_OPEN, Command, Operator, axis_rotation, gripper_rotation

TRANSIT_SPEED = 0.55  # m/s (free-space moves are mostly limited by joint speed anyway)
PRE_GRASP_DISTANCE = 0.08  # m before a grasp the hand stops and lines up
APPROACH_SPEED = 0.3
MANIPULATION_SPEED = 0.22
LEAD_ANGLE = 0.2  # rad a door pull aims ahead of the door's measured angle
HANDLE_DEPTH = 0.01  # handle centre just ahead of the end-effector site: deep between the pads
KNOB_GRASP_DEPTH = 0.028  # bar centre ahead of the site: deep in the pads, fingertips at the disc
KNOB_TWIST_LEAD = 0.5  # rad the wrist twists ahead of the knob: the grip wedges and drives it
# Gripper pitch per target (negative: pointing down), chosen for reach in the arm's family:
# the kettle handle is low and near, the light lever and knobs at shoulder height.
KETTLE_PITCH = -0.9
LIGHT_PITCH = 0.0
BOTTOM_KNOB_PITCH = -0.1
TOP_KNOB_PITCH = 0.2


def yaw_of(direction: np.ndarray) -> float:
    """Yaw of a horizontal approach direction, 0 for +y (into the kitchen)."""
    return float(np.arctan2(-direction[0], direction[1]))


def open_microwave(op: Operator) -> Iterator[Command]:
    # Pointing down keeps this low, far handle inside the arm's reach.
    yield from pull_door(op, "microwave", "microwave", "microdoorroot", "microhandle_site",
                         opening=-1.0, target=op.vary(-0.6, -0.52), pitch=-0.7, yaw_offset=0.0, max_lag=0.03)


def move_kettle(op: Operator) -> Iterator[Command]:
    # Grasp the handle bar from the front-top with the fingers across it (rolled 90 degrees).
    rotation = gripper_rotation(pitch=KETTLE_PITCH, roll=np.pi / 2)
    approach = rotation[:, 2]
    handle = op.jitter(op.site("kettle_site"), contact=True)
    # Twice the usual pre-grasp distance: nearer, the fingers come within a swing's clearance
    # of the kettle, and every swing to it is refused.
    yield from op.transit("kettle:reach", op.jitter(handle - 2.0 * PRE_GRASP_DISTANCE * approach), rotation, TRANSIT_SPEED,
                          GRIPPER_OPEN)
    grasp = handle - 0.015 * approach
    yield from op.hesitate("kettle:reach")
    yield from op.move("kettle:approach", [grasp], rotation, APPROACH_SPEED, tolerance=0.006, max_settle=6)
    yield from op.grip("kettle:grasp", GRIPPER_CLOSED, steps=5)
    yield from op.hesitate("kettle:grasp")
    lift = grasp + np.array([0, 0, op.vary(0.05, 0.08)])
    yield from op.move("kettle:lift", [lift], rotation, APPROACH_SPEED, tolerance=0.02)
    kettle_lifted = op.body_frame("kettle")[0]
    destination = np.array([op.vary(-0.26, -0.22), op.vary(0.58, 0.66), 0.0])
    carry = op.ee_position() + destination - np.array([kettle_lifted[0], kettle_lifted[1], 0.0])
    yield from op.move("kettle:carry", [carry], rotation, MANIPULATION_SPEED, tolerance=0.02)
    lowered = carry - np.array([0, 0, carry[2] - grasp[2] - 0.01])
    yield from op.move("kettle:place", [lowered], rotation, APPROACH_SPEED, tolerance=0.02)
    yield from op.grip("kettle:release", GRIPPER_OPEN, steps=4)
    op.exit_offset = np.array([0.0, -0.12, 0.06])  # out from under the hood, kettle left behind


def switch_light(op: Operator) -> Iterator[Command]:
    # Push the lever's tip leftwards (-x) with the side of the closed fingers.
    rotation = gripper_rotation(pitch=LIGHT_PITCH)
    tip = op.jitter(op.site("light_site"), contact=True)
    start = tip + np.array([0.05, -0.035, 0.0])
    yield from op.transit("light_switch:reach", op.jitter(start + np.array([0.0, -0.07, 0.0])),
                          rotation, TRANSIT_SPEED, GRIPPER_CLOSED)
    yield from op.hesitate("light_switch:reach")
    yield from op.move("light_switch:approach", [start], rotation, APPROACH_SPEED, tolerance=0.008, max_settle=6)
    end = tip + np.array([-0.08, -0.035, 0.0])
    yield from push(op, "light_switch:push", end, rotation,
                    lambda: op.joint("light_switch") <= -0.64, lambda: op.joint("light_switch") + 0.64)
    op.exit_offset = np.array([0.02, -0.08, 0.0])


def open_slide_cabinet(op: Operator) -> Iterator[Command]:
    # Push the handle rightwards (+x); fingers stacked vertically keep the hand narrow in x.
    rotation = gripper_rotation(pitch=-0.1, roll=np.pi / 2)
    handle = op.jitter(op.site("slide_site"), contact=True) + np.array([0, 0, op.vary(-0.05, 0.05)])
    start = handle + np.array([-0.055, -0.03, 0.0])
    # The pre-pose stands back, up and right of the push start: its wrist stays clear of the right
    # hinge door when that is open (9 cm right: at 4 a door that had coasted on to ~1.3 rad stood
    # in the reach), and the approach comes in along the handle.
    yield from op.transit("slide_cabinet:reach", op.jitter(start + np.array([0.09, -0.14, 0.06])),
                          rotation, TRANSIT_SPEED, GRIPPER_CLOSED)
    yield from op.hesitate("slide_cabinet:reach")
    yield from op.move("slide_cabinet:approach", [start], rotation, APPROACH_SPEED, tolerance=0.008, max_settle=6)
    target = op.vary(0.25, 0.33)
    end = start + np.array([target + 0.04, 0.0, 0.0])
    yield from push(op, "slide_cabinet:push", end, rotation,
                    lambda: op.joint("slide_cabinet") >= target, lambda: target - op.joint("slide_cabinet"))
    op.exit_offset = np.array([-0.02, -0.1, 0.0])


def open_hinge_cabinet(op: Operator) -> Iterator[Command]:
    # Gripper turned 0.4 rad further left than the pull: the far handle is reached with a less
    # stretched arm, and one finger pad takes part of the pull by its normal force. In the pull
    # it turns on to 0.7: that pad then bears more of the load, so the handle stays between the
    # pads when the hand strays off the arc (under 0.02 rad of joint noise, 20 of 30 pulls held
    # against 7 of 30 at 0.4); grasping at 0.7 misses the handle more often.
    yield from pull_door(op, "hinge_cabinet", "right_hinge_cabinet", "hingerightdoor", "hinge_site2",
                         opening=1.0, target=op.vary(1.2, 1.26), pitch=0.0, yaw_offset=0.4, max_lag=0.02,
                         pull_yaw_offset=0.7)
    # Leave downwards and back towards the robot: from under the open door (z > 2.4) and out of
    # its swing the arm is free to move anywhere; straight down leaves the wrist at its edge.
    op.exit_offset = np.array([0.0, -0.15, -0.2])


def pull_door(op: Operator, task: str, joint: str, door_body: str, handle_site: str,
              opening: float, target: float, pitch: float, yaw_offset: float,
              max_lag: float, pull_yaw_offset: float | None = None) -> Iterator[Command]:
    """Grasp a vertical door handle and walk it round the hinge to `target` (rad).

    The gripper always points against the handle's direction of travel, so the pull is
    carried by both finger pads (a sideways pull would pry the fingers open)."""
    hinge, _ = op.body_frame(door_body)
    start_angle = op.joint(joint)
    offset = op.site(handle_site) - hinge
    radius = np.array([offset[0], offset[1], 0.0])  # horizontal lever arm of the handle
    height = np.array([0.0, 0.0, offset[2]])

    def handle_at(angle: float) -> np.ndarray:
        return hinge + height + axis_rotation((0, 0, 1), angle - start_angle) @ radius

    def grip_rotation(angle: float, yaw: float = yaw_offset) -> np.ndarray:
        arm = axis_rotation((0, 0, 1), angle - start_angle) @ radius
        travel = opening * np.cross([0.0, 0.0, 1.0], arm)
        return gripper_rotation(yaw=yaw_of(-travel) + yaw, pitch=pitch)

    rotation = grip_rotation(start_angle)
    handle = op.jitter(op.site(handle_site), contact=True)
    yield from op.transit(f"{task}:reach", op.jitter(handle - PRE_GRASP_DISTANCE * rotation[:, 2]), rotation, TRANSIT_SPEED,
                          GRIPPER_OPEN)
    yield from op.hesitate(f"{task}:reach")
    yield from op.move(f"{task}:approach", [handle - HANDLE_DEPTH * rotation[:, 2]], rotation,
                       APPROACH_SPEED, tolerance=0.008, max_settle=6)
    yield from op.grip(f"{task}:grasp", GRIPPER_CLOSED)

    def arc_goal() -> tuple[np.ndarray, np.ndarray]:
        # Aim a little ahead of the door's measured angle, along the handle's arc.
        lead = op.joint(joint) + opening * LEAD_ANGLE
        goal_rotation = grip_rotation(lead, yaw_offset if pull_yaw_offset is None else pull_yaw_offset)
        goal = handle_at(lead) - HANDLE_DEPTH * goal_rotation[:, 2]
        # Let the hand ride up and down the vertical handle as the arm deflects: holding a
        # fixed height would load the grip vertically and use up the friction it pulls with.
        goal[2] = np.clip(op.ee_position()[2], goal[2] - 0.03, goal[2] + 0.03)
        return goal, goal_rotation

    yield from op.follow(f"{task}:pull", arc_goal, lambda: opening * (op.joint(joint) - target) >= 0,
                         lambda: float(np.linalg.norm(radius)) * opening * (target - op.joint(joint)),
                         MANIPULATION_SPEED, compliant=True, max_lag=max_lag)
    yield from op.grip(f"{task}:release", GRIPPER_OPEN, steps=3)
    # Back straight off the handle first: moving sideways would hook its connector bars. A hand
    # turned further for the pull turns back to its grasp yaw on the way, or its exit would
    # sweep into the neighbouring door.
    release_rotation = (op.reference_rotation if pull_yaw_offset is None
                        else grip_rotation(op.joint(joint) + opening * LEAD_ANGLE))
    back = op.reference_position - 0.08 * release_rotation[:, 2]
    yield from op.move(f"{task}:release", [back], release_rotation, APPROACH_SPEED, tolerance=0.03, max_settle=0)
    op.exit_offset = np.array([0.0, 0.0, 0.04])


def turn_knob(task: str, knob_site: str, joint: str, pitch: float) -> Callable[[Operator], Iterator[Command]]:
    """Grip the knob's bar and twist the wrist about the knob's axis (world +y)."""

    def plan(op: Operator) -> Iterator[Command]:
        # Yawed slightly right: the straight-on pose leaves the wrist at its limit mid-turn.
        rotation = gripper_rotation(yaw=-0.2, pitch=pitch)
        approach = rotation[:, 2]
        centre = op.jitter(op.site(knob_site), contact=True)
        grasp = centre - KNOB_GRASP_DEPTH * approach
        yield from op.transit(f"{task}:reach", op.jitter(grasp - PRE_GRASP_DISTANCE * approach), rotation, TRANSIT_SPEED,
                              GRIPPER_OPEN)
        yield from op.hesitate(f"{task}:reach")
        # Loose tolerance: the fingertips rest on the knob's disc short of the target.
        yield from op.move(f"{task}:approach", [grasp], rotation, APPROACH_SPEED, tolerance=0.012, max_settle=4)
        yield from op.grip(f"{task}:grasp", GRIPPER_CLOSED)
        # A negative knob angle is a positive turn about world +y (the knob's axis points at us).
        target_angle = op.vary(-0.68, -0.62)

        def twist_goal() -> tuple[np.ndarray, np.ndarray]:
            # Twist a little further than the knob's measured angle (closed loop on the knob).
            twist = axis_rotation((0, 1, 0), min(-op.joint(joint) + KNOB_TWIST_LEAD, -target_angle + 0.05))
            return centre + twist @ (grasp - centre), twist @ rotation

        yield from op.follow(f"{task}:turn", twist_goal, lambda: op.joint(joint) <= target_angle,
                             lambda: 0.05 * (op.joint(joint) - target_angle), MANIPULATION_SPEED)
        yield from op.grip(f"{task}:release", GRIPPER_OPEN, steps=3)
        op.exit_offset = -0.08 * op.reference_rotation[:, 2]

    return plan


def push(op: Operator, phase: str, end: np.ndarray, rotation: np.ndarray,
         done: Callable[[], bool], remaining: Callable[[], float]) -> Iterator[Command]:
    """Slide the reference towards `end` until the pushed joint reports `done`."""
    yield from op.follow(phase, lambda: (end, rotation), done, remaining, MANIPULATION_SPEED)


SKILLS: dict[str, Callable[[Operator], Iterator[Command]]] = {
    "microwave": open_microwave,
    "kettle": move_kettle,
    "light_switch": switch_light,
    "slide_cabinet": open_slide_cabinet,
    "hinge_cabinet": open_hinge_cabinet,
    "bottom_burner": turn_knob("bottom_burner", "knob2_site", "knob_Joint_2", pitch=BOTTOM_KNOB_PITCH),
    # Pitched up: the forearm passes below the right hinge door's swing, open or not.
    "top_burner": turn_knob("top_burner", "knob4_site", "knob_Joint_4", pitch=TOP_KNOB_PITCH),
}
