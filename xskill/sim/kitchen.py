"""The Franka kitchen: model loading, task definitions and a Gymnasium environment.

The MJCF assets ship inside the gymnasium-robotics wheel. Its own `FrankaKitchen` env class
crashes with mujoco >= 3.12, so only its asset files are used here.
"""

import importlib.util
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium
import mujoco
import numpy as np

from xskill.config import CameraParams

CONTROL_TIMESTEP = 0.08  # 40 physics steps of 0.002 s: 12.5 Hz, as in D4RL / Gymnasium-Robotics
FRAME_SKIP = 40
MAX_STEPS = 280
N_ROBOT_JOINTS = 9  # 7 arm joints + 2 fingers, qpos[0:9]
OBJECT_QPOS = slice(9, 30)  # the 21 kitchen-object qpos entries
END_EFFECTOR_SITE = "end_effector"
ROBOT_ROOT_BODY = "panda0_link0"

# Franka joint velocity limits (rad/s, fingers m/s), the values noted beside each actuator in
# franka_assets/actuator.xml. The env clips each step's target to qpos +- limit * dt.
JOINT_VELOCITY_LIMITS = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.9671, 0.2, 0.2])

# Initial state used by Gymnasium-Robotics' KitchenEnv (taken from D4RL): the arm poised in
# front of the stove, doors closed, kettle on the bottom-left burner. The model's keyframe is a
# slightly different pose; this one is the standard start of the published kitchen datasets.
INIT_QPOS = np.array([
    1.48388023e-01, -1.76848573e00, 1.84390296e00, -2.47685760e00, 2.60252026e-01,
    7.12533105e-01, 1.59515394e00, 4.79267505e-02, 3.71350919e-02, -2.66279850e-04,
    -5.18043486e-05, 3.12877220e-05, -4.51199853e-05, -3.90842156e-06, -4.22629655e-05,
    6.28065475e-05, 4.04984708e-05, 4.62730939e-04, -2.26906415e-04, -4.65501369e-04,
    -6.44129196e-03, -1.77048263e-03, 1.08009684e-03, -2.69397440e-01, 3.50383255e-01,
    1.61944683e00, 1.00618764e00, 4.06395120e-03, -6.62095997e-03, -2.68278933e-04,
])


class TaskSpec(NamedTuple):
    qpos_indices: tuple[int, ...]
    goal: tuple[float, ...]


# Success = L2 distance of these qpos entries to the goal below COMPLETION_THRESHOLD
# (Gymnasium-Robotics OBS_ELEMENT_INDICES / OBS_ELEMENT_GOALS / BONUS_THRESH).
TASKS: dict[str, TaskSpec] = {
    "microwave": TaskSpec((22,), (-0.75,)),
    "kettle": TaskSpec((23, 24, 25, 26, 27, 28, 29), (-0.23, 0.75, 1.62, 0.99, 0.0, 0.0, -0.06)),
    "light_switch": TaskSpec((17, 18), (-0.69, -0.05)),
    "slide_cabinet": TaskSpec((19,), (0.37,)),
    "hinge_cabinet": TaskSpec((20, 21), (0.0, 1.45)),
    "bottom_burner": TaskSpec((11, 12), (-0.88, -0.01)),
    "top_burner": TaskSpec((15, 16), (-0.92, -0.01)),
}
COMPLETION_THRESHOLD = 0.3
EVAL_ORDER = ("microwave", "kettle", "light_switch", "slide_cabinet")


def task_distance(name: str, qpos: np.ndarray) -> float:
    spec = TASKS[name]
    return float(np.linalg.norm(np.asarray(qpos)[list(spec.qpos_indices)] - np.asarray(spec.goal)))


def task_done(name: str, qpos: np.ndarray) -> bool:
    return task_distance(name, qpos) < COMPLETION_THRESHOLD


def completed_tasks(qpos: np.ndarray) -> set[str]:
    return {name for name in TASKS if task_done(name, qpos)}


def kitchen_assets_dir() -> Path:
    # find_spec locates the package without executing it: importing gymnasium_robotics prints
    # warnings and registers envs, none of which is needed for the asset files.
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("gymnasium-robotics is not installed: it ships the kitchen assets")
    package_dir = Path(next(iter(spec.submodule_search_locations)))
    return package_dir / "envs" / "assets" / "kitchen_franka" / "kitchen_assets"


def load_kitchen_spec() -> mujoco.MjSpec:
    return mujoco.MjSpec.from_file(str(kitchen_assets_dir() / "kitchen_env_model.xml"))


def load_kitchen_model() -> mujoco.MjModel:
    """The kitchen exactly as shipped (no gravity compensation)."""
    return load_kitchen_spec().compile()


RENDER_MESH_CELL = 0.008  # m: the arm's visual meshes simplified to this (134k -> 24k triangles)


def load_render_model() -> mujoco.MjModel:
    """The kitchen as the camera renders it: the shipped model with the arm's visual meshes
    simplified by vertex clustering (sim/meshes.py). Rendering a frame takes about a third less
    time on the software renderer, and a 128 px frame changes by 0.5 / 255 on average. Only for
    rendering stored states: the physics runs on load_env_model's meshes."""
    from xskill.sim.meshes import cluster_vertices, read_stl

    spec = load_kitchen_spec()
    mesh_dir = kitchen_assets_dir() / spec.meshdir
    for mesh in spec.meshes:
        if mesh.name.endswith("_viz") and mesh.name.startswith(("link", "hand")):
            vertices, faces = cluster_vertices(*read_stl(mesh_dir / mesh.file), RENDER_MESH_CELL)
            mesh.file = ""
            mesh.uservert = vertices.astype(np.float32).ravel()
            mesh.userface = faces.astype(np.int32).ravel()
    return spec.compile()


def robot_bodies(spec: mujoco.MjSpec) -> list[mujoco.MjsBody]:
    """Every body of the robot: its pedestal (the unnamed parent of panda0_link0), then the arm."""
    mount = spec.body(ROBOT_ROOT_BODY).parent
    bodies, pending = [mount], [spec.body(ROBOT_ROOT_BODY)]
    while pending:
        body = pending.pop()
        bodies.append(body)
        pending.extend(body.bodies)
    return bodies


def load_env_model() -> mujoco.MjModel:
    """The kitchen as KitchenEnv simulates it: shipped model plus two physics changes.

    1. Gravity compensation in the arm's servos. Why here and not in the action: a real
       Franka's joint controller cancels gravity itself, and keeping the bias term out of the
       action makes the action the joint target the operator means, so a policy learns and
       replays plain targets. The force is routed through the actuators (actgravcomp), so it
       obeys their force limits like a real servo.
    2. Elliptic friction cones with impratio 10, MuJoCo's recommended setting for grasping.
       With the shipped pyramidal cones (impratio 1) a grasped handle creeps out of the
       fingers under a few newtons: the microwave door stopped after 0.2 rad and the hinge
       door never opened. Geometry, masses, joints and task definitions are untouched.
    """
    spec = load_kitchen_spec()
    for body in robot_bodies(spec)[1:]:
        body.gravcomp = 1.0
    for joint in spec.joints:
        if joint.name.startswith("robot:"):
            joint.actgravcomp = True
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10.0
    return spec.compile()


def sim_state(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    parts = [data.qpos, data.qvel] + ([data.act] if model.na else [])
    return np.concatenate(parts).astype(np.float64)


def sim_state_size(model: mujoco.MjModel) -> int:
    return model.nq + model.nv + model.na


def set_sim_state(model: mujoco.MjModel, data: mujoco.MjData, state: np.ndarray) -> None:
    state = np.asarray(state, dtype=np.float64)
    expected = sim_state_size(model)
    if state.shape != (expected,):
        raise ValueError(
            f"sim state has shape {state.shape}, expected ({expected},) = nq {model.nq} + "
            f"nv {model.nv} + na {model.na} for this model"
        )
    data.qpos[:] = state[: model.nq]
    data.qvel[:] = state[model.nq : model.nq + model.nv]
    if model.na:
        data.act[:] = state[model.nq + model.nv :]


def end_effector_pose(model: mujoco.MjModel, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
    site = model.site(END_EFFECTOR_SITE).id
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, data.site_xmat[site])
    return data.site_xpos[site].copy(), quat


class KitchenEnv(gymnasium.Env):
    """Franka kitchen with absolute joint-position actions.

    action: 9 joint-position targets (7 arm joints, 2 fingers), clipped to the actuators'
    ctrlrange and to qpos +- JOINT_VELOCITY_LIMITS * dt around the measured position.
    The servos compensate gravity and friction cones are elliptic (see load_env_model).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": round(1 / CONTROL_TIMESTEP)}

    def __init__(
        self,
        render_size: int | None = None,
        init_noise: float = 0.01,
        obs_noise: float = 0.0,
        max_steps: int = MAX_STEPS,
        image_every_step: bool = True,
        camera: CameraParams | None = None,
    ):
        """render_size: the camera's side (None: no camera); image_every_step: every observation carries
        the camera frame (False: none does, and a caller renders the frames it reads with `render`);
        camera: where it looks (None: the default view, the profiles' `sim.camera`)."""
        self.model = load_env_model()
        self.data = mujoco.MjData(self.model)
        self.init_noise = init_noise
        self.obs_noise = obs_noise
        self.max_steps = max_steps
        self.render_size = render_size
        self.image_every_step = image_every_step
        self._renderer = None
        if render_size is not None:
            from xskill.sim.render import SceneRenderer

            self._renderer = SceneRenderer(load_render_model(), render_size, camera or CameraParams())
        self._ee_site = self.model.site(END_EFFECTOR_SITE).id
        self._ctrl_low, self._ctrl_high = self.model.actuator_ctrlrange.T.copy()
        self._max_step_change = JOINT_VELOCITY_LIMITS * CONTROL_TIMESTEP
        self._steps = 0
        self._completed: list[str] = []

        self.action_space = gymnasium.spaces.Box(self._ctrl_low, self._ctrl_high, dtype=np.float64)
        spaces = {
            "qpos": gymnasium.spaces.Box(-np.inf, np.inf, (N_ROBOT_JOINTS,), np.float64),
            "qvel": gymnasium.spaces.Box(-np.inf, np.inf, (N_ROBOT_JOINTS,), np.float64),
            "ee_pos": gymnasium.spaces.Box(-np.inf, np.inf, (3,), np.float64),
            "ee_quat": gymnasium.spaces.Box(-1.0, 1.0, (4,), np.float64),
            "object_qpos": gymnasium.spaces.Box(-np.inf, np.inf, (21,), np.float64),
        }
        if render_size is not None and image_every_step:
            spaces["image"] = gymnasium.spaces.Box(0, 255, (render_size, render_size, 3), np.uint8)
        self.observation_space = gymnasium.spaces.Dict(spaces)

    @property
    def completed(self) -> list[str]:
        return list(self._completed)

    @property
    def steps(self) -> int:
        return self._steps

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        mujoco.mj_resetData(self.model, self.data)
        qpos = INIT_QPOS.copy()
        qpos[:7] += self.np_random.uniform(-self.init_noise, self.init_noise, size=7)
        # The published pose has one finger slightly past its 0.04 limit; start inside it.
        joint_ranges = self.model.jnt_range[:N_ROBOT_JOINTS]
        qpos[:N_ROBOT_JOINTS] = np.clip(qpos[:N_ROBOT_JOINTS], joint_ranges[:, 0], joint_ranges[:, 1])
        self.data.qpos[:] = qpos
        self.data.ctrl[:] = np.clip(qpos[:N_ROBOT_JOINTS], self._ctrl_low, self._ctrl_high)
        mujoco.mj_forward(self.model, self.data)
        self._steps = 0
        self._completed = []
        self._record_completions()
        return self._observation(), self._info()

    def step(self, action):
        target = self.clip_action(action)
        self.data.ctrl[:] = target
        mujoco.mj_step(self.model, self.data, nstep=FRAME_SKIP)
        self._steps += 1
        newly_done = self._record_completions()
        truncated = self._steps >= self.max_steps
        return self._observation(), float(len(newly_done)), False, truncated, self._info()

    def clip_action(self, action) -> np.ndarray:
        """The joint target the servos actually receive for this action."""
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (N_ROBOT_JOINTS,):
            raise ValueError(f"action must have shape ({N_ROBOT_JOINTS},), got {action.shape}")
        qpos = self.data.qpos[:N_ROBOT_JOINTS]
        target = np.clip(action, qpos - self._max_step_change, qpos + self._max_step_change)
        return np.clip(target, self._ctrl_low, self._ctrl_high)

    def get_sim_state(self) -> np.ndarray:
        return sim_state(self.model, self.data)

    def set_sim_state(self, state: np.ndarray) -> None:
        set_sim_state(self.model, self.data, state)
        mujoco.mj_forward(self.model, self.data)

    def render(self):
        if self._renderer is None:
            raise RuntimeError("create KitchenEnv(render_size=...) to render")
        return self._renderer.render_state(self.get_sim_state())

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def _record_completions(self) -> list[str]:
        newly_done = [
            name for name in TASKS if name not in self._completed and task_done(name, self.data.qpos)
        ]
        self._completed.extend(newly_done)
        return newly_done

    def _observation(self) -> dict[str, np.ndarray]:
        qpos = self.data.qpos[:N_ROBOT_JOINTS].copy()
        object_qpos = self.data.qpos[OBJECT_QPOS].copy()
        if self.obs_noise > 0:
            qpos += self.np_random.normal(0.0, self.obs_noise, size=qpos.shape)
            object_qpos += self.np_random.normal(0.0, self.obs_noise, size=object_qpos.shape)
        ee_pos, ee_quat = end_effector_pose(self.model, self.data)
        obs = {
            "qpos": qpos,
            "qvel": self.data.qvel[:N_ROBOT_JOINTS].copy(),
            "ee_pos": ee_pos,
            "ee_quat": ee_quat,
            "object_qpos": object_qpos,
        }
        if self._renderer is not None and self.image_every_step:
            obs["image"] = self._renderer.render_state(self.get_sim_state())
        return obs

    def _info(self) -> dict[str, Any]:
        return {"completed": list(self._completed), "sim_state": self.get_sim_state()}
