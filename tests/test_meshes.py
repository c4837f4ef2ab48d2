"""The render model: the arm's visual meshes simplified, the images all but unchanged."""

import mujoco
import numpy as np
import pytest

from xskill.sim.kitchen import load_kitchen_model, load_render_model
from xskill.sim.meshes import STL_TRIANGLE, cluster_vertices, read_stl
from xskill.sim.render import SceneRenderer


def write_stl(path, triangles):
    records = np.zeros(len(triangles), STL_TRIANGLE)
    records["vertices"] = triangles
    path.write_bytes(b"\0" * 80 + np.uint32(len(triangles)).tobytes() + records.tobytes())


def test_stl_corners_are_welded_and_a_truncated_file_is_refused(tmp_path):
    square = np.array([[[0, 0, 0], [1, 0, 0], [1, 1, 0]], [[0, 0, 0], [1, 1, 0], [0, 1, 0]]], np.float32)
    write_stl(tmp_path / "square.stl", square)
    vertices, faces = read_stl(tmp_path / "square.stl")
    assert vertices.shape == (4, 3) and faces.shape == (2, 3)
    assert np.allclose(vertices[faces], square)
    (tmp_path / "bad.stl").write_bytes((tmp_path / "square.stl").read_bytes()[:-10])
    with pytest.raises(ValueError, match="bad.stl: not a binary STL"):
        read_stl(tmp_path / "bad.stl")


def test_clustering_merges_close_vertices_and_drops_collapsed_triangles():
    # a strip of 4 triangles; the two right-hand vertices lie 1 mm apart
    vertices = np.array([[0, 0, 0], [0, 1, 0], [1, 0, 0], [1, 1, 0], [1.001, 0, 0], [1.001, 1, 0]], float)
    faces = np.array([[0, 2, 1], [1, 2, 3], [2, 4, 3], [3, 4, 5]])
    merged, kept = cluster_vertices(vertices, faces, cell=0.1)
    assert len(merged) == 4 and len(kept) == 2  # the sliver between x = 1 and 1.001 is gone
    normal = np.cross(merged[kept[0, 1]] - merged[kept[0, 0]], merged[kept[0, 2]] - merged[kept[0, 0]])
    assert normal[2] > 0  # winding kept: (0, 2, 1) faces +z


def test_the_render_model_renders_the_kitchen_as_shipped():
    shipped, simplified = load_kitchen_model(), load_render_model()
    arm = [m.id for m in (shipped.mesh(i) for i in range(shipped.nmesh)) if m.name.endswith("_viz")]
    assert simplified.mesh_facenum[arm].sum() < 0.25 * shipped.mesh_facenum[arm].sum()
    frames = []
    for model in (shipped, simplified):
        data = mujoco.MjData(model)
        data.qpos[:7] += np.array([0.3, -0.2, 0.1, 0.4, -0.3, 0.2, 0.1])  # the arm out of its rest pose
        mujoco.mj_forward(model, data)
        renderer = SceneRenderer(model, 96)
        frames.append(renderer.render(data).astype(int))
        renderer.close()
    difference = np.abs(frames[0] - frames[1])
    assert difference.mean() < 2.0 and (difference.max(-1) > 40).mean() < 0.01
