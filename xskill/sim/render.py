"""Offscreen rendering of kitchen scenes from the paper's camera, tuned for speed."""

import mujoco
import numpy as np

from xskill.config import CameraParams
from xskill.sim.kitchen import set_sim_state


def free_camera(params: CameraParams = CameraParams()) -> mujoco.MjvCamera:
    """The free camera of the paper and Gymnasium-Robotics by default (the model's own cameras
    are badly placed): distance 2.2, azimuth 70, elevation -35, lookat (-0.2, 0.5, 2.0)."""
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.distance = params.distance
    camera.azimuth = params.azimuth
    camera.elevation = params.elevation
    camera.lookat[:] = params.lookat
    return camera


def configure_fast_rendering(model: mujoco.MjModel, size: int) -> None:
    """Visual settings that cut a software-rendered frame from ~570 ms to tens of ms.

    Changes only rendering fields of the model: the 4096 shadow map and 8x multisampling
    dominate the cost, and the default 2560x1920 offscreen buffer is far larger than needed.
    """
    model.vis.quality.shadowsize = 0
    model.vis.quality.offsamples = 0
    model.vis.global_.offwidth = size
    model.vis.global_.offheight = size


def disable_costly_effects(scene: mujoco.MjvScene) -> None:
    scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
    scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
    scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False


class SceneRenderer:
    """Square RGB frames of `size` pixels from a free camera (the paper's by default).

    Owns its own MjData, so rendering stored sim states never disturbs a running simulation.
    """

    def __init__(self, model: mujoco.MjModel, size: int, camera: CameraParams = CameraParams()):
        configure_fast_rendering(model, size)
        self.model = model
        self.size = size
        self.camera = free_camera(camera)
        self._data = mujoco.MjData(model)
        self._renderer = mujoco.Renderer(model, size, size)
        disable_costly_effects(self._renderer.scene)

    def render(self, data: mujoco.MjData, out: np.ndarray | None = None) -> np.ndarray:
        self._renderer.update_scene(data, self.camera)
        return self._renderer.render(out=out)

    def render_state(self, state: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """The frame of one sim state (qpos ++ qvel [++ act]), set on this renderer's own data."""
        set_sim_state(self.model, self._data, state)
        mujoco.mj_forward(self.model, self._data)
        return self.render(self._data, out=out)

    def render_states(self, states: np.ndarray) -> np.ndarray:
        """Frames (T, H, W, 3) uint8 of sim states (T, S)."""
        states = np.asarray(states, dtype=np.float64)
        frames = np.empty((len(states), self.size, self.size, 3), np.uint8)
        for frame, state in zip(frames, states, strict=True):
            self.render_state(state, out=frame)
        return frames

    def close(self) -> None:
        self._renderer.close()


def render_segmentation(model: mujoco.MjModel, data: mujoco.MjData, size: int) -> np.ndarray:
    """(H, W) int array of the geom id seen at each pixel from the paper camera, -1 for none."""
    configure_fast_rendering(model, size)
    with mujoco.Renderer(model, size, size) as renderer:
        renderer.enable_segmentation_rendering()
        renderer.update_scene(data, free_camera())
        disable_costly_effects(renderer.scene)
        ids_and_types = renderer.render()
    object_ids, object_types = ids_and_types[..., 0], ids_and_types[..., 1]
    return np.where(object_types == mujoco.mjtObj.mjOBJ_GEOM, object_ids, -1)


def visible_geoms(model: mujoco.MjModel, data: mujoco.MjData, size: int) -> set[int]:
    return {int(geom) for geom in np.unique(render_segmentation(model, data, size)) if geom >= 0}
