"""Scene invariants: naming, camera conventions, rendering and per-view ground truth."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from ambigrasp.envs.camera import CameraPose, intrinsics_from_fovy, project
from ambigrasp.envs.ground_truth import view_ground_truth
from ambigrasp.envs.objects import OBJECT_NAMES, load_object
from ambigrasp.envs.rendering import SceneRenderer
from ambigrasp.envs.scene import SCENE_XML, Scene, closing_direction, unnamed_elements
from ambigrasp.perception.rotations import axis_angle_to_quat, geodesic_distance


@pytest.fixture(scope="module")
def scene():
    return Scene([load_object(n) for n in OBJECT_NAMES])


@pytest.fixture(scope="module")
def renderer(scene):
    r = SceneRenderer(scene.model, "perception", 128, 128)
    yield r
    r.close()


def test_every_element_is_named(scene):
    assert unnamed_elements(scene.model) == []
    assert unnamed_elements(mujoco.MjModel.from_xml_path(str(SCENE_XML))) == []


def test_jaw_opens_to_8cm_and_closes_along_documented_direction(scene):
    m = scene.model
    rng = m.jnt_range[m.joint("finger_left_slide").id]
    assert 2 * rng[1] == pytest.approx(0.08)
    np.testing.assert_allclose(closing_direction(0.0), [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(closing_direction(np.pi / 2), [-1, 0, 0], atol=1e-12)


def test_intrinsics_principal_point_and_focal():
    K = intrinsics_from_fovy(90.0, 64, 64)
    assert K[0, 0] == pytest.approx(32.0)
    assert K[0, 2] == pytest.approx(31.5)
    with pytest.raises(ValueError, match="fovy_deg must be in"):
        intrinsics_from_fovy(0.0, 64, 64)


def _place_upright(scene: Scene, name: str, xy, yaw: float) -> None:
    obj = scene.objects[name]
    scene.reset()
    q = axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), yaw)
    z = -obj.model_info["min_z"]
    scene.set_object_pose(name, np.array([xy[0], xy[1], z]), q)
    scene.forward()


def test_projection_matches_render(scene, renderer):
    """The OpenCV K and camera pose put the object where the renderer draws it."""
    _place_upright(scene, "cube", (0.02, 0.01), 0.3)
    cam: CameraPose = renderer.camera_pose(scene.data)
    t, _ = scene.object_pose("cube")
    uv = project(renderer.K, cam.world_to_cam(t))
    seg = renderer.segmentation(scene.data)
    ids = set(scene.handles["cube"].visual_geom_ids.values())
    vs, us = np.nonzero(np.isin(seg, list(ids)))
    # The projected centre lies within a pixel of the silhouette's centre of mass.
    assert abs(us.mean() - uv[0]) < 1.5 and abs(vs.mean() - uv[1]) < 1.5
    depth = renderer.depth(scene.data)
    z_cam = cam.world_to_cam(t)[2]
    # The cube's visible front face is nearer than its centre, by at most its half diagonal.
    d = depth[int(round(uv[1])), int(round(uv[0]))]
    assert z_cam - 0.05 < d < z_cam


def test_cup_handle_visible_is_unambiguous_hidden_is_an_arc(scene, renderer):
    # The handle sits on the cup's +x side; the camera looks along +y.
    _place_upright(scene, "cup", (0.0, 0.0), -np.pi / 2)  # handle towards the camera
    gt = view_ground_truth(scene, renderer, "cup")
    assert gt.feature_pixels > 20
    assert not gt.ambiguous and len(gt.equivalent_quats) == 1
    _place_upright(scene, "cup", (0.0, 0.0), np.pi / 2)  # handle away, behind the body
    gt = view_ground_truth(scene, renderer, "cup")
    assert gt.feature_pixels < 3
    assert gt.ambiguous and 2 <= len(gt.equivalent_quats) < 36  # an arc, not the whole turn
    np.testing.assert_allclose(np.abs(gt.axis), [0, 0, 1], atol=1e-6)
    _, q = scene.object_pose("cup")
    assert float(np.min(geodesic_distance(q[None], gt.equivalent_quats))) < 1e-6


def _place_flipped(scene: Scene, name: str, xy, yaw: float) -> None:
    """Upside down (turned half about x), resting on what was its top."""
    from ambigrasp.perception.rotations import quat_multiply

    info = scene.objects[name].model_info
    scene.reset()
    q = quat_multiply(
        axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), yaw),
        axis_angle_to_quat(np.array([1.0, 0.0, 0.0]), np.pi),
    )
    scene.set_object_pose(name, np.array([xy[0], xy[1], info["min_z"] + info["size_z"]]), q)
    scene.forward()


@pytest.mark.parametrize(
    ("name", "yaw", "place"),
    [("cup", np.pi / 2, _place_upright), ("marked_cylinder", 0.4, _place_flipped)],
)
def test_hidden_feature_candidates_match_full_renders(scene, renderer, name, yaw, place):
    """The ground truth draws its candidate poses in windows of scratch states; the kept set
    is the one that full-image segmentation renders of each candidate give, and the scene's
    own state is never written."""
    from ambigrasp.envs.ground_truth import CANDIDATE_STEP_RAD, FEATURE_MIN_PIXELS
    from ambigrasp.envs.scene_poser import ScenePoser
    from ambigrasp.perception.rotations import matrix_to_quat, quat_to_matrix

    obj = scene.objects[name]
    ids = [scene.handles[name].visual_geom_ids[p] for p in obj.feature_parts]
    poser = ScenePoser(scene, renderer)
    for k in range(4):
        place(scene, name, (0.01 * k, -0.01 * k), yaw + 1.3 * k)
        if np.isin(renderer.segmentation(scene.data), ids).sum() >= FEATURE_MIN_PIXELS:
            continue  # the feature shows: no candidates are drawn
        qpos, xpos = scene.data.qpos.copy(), scene.data.xpos.copy()
        gt = view_ground_truth(scene, renderer, name, poser)
        np.testing.assert_array_equal(scene.data.qpos, qpos)
        np.testing.assert_array_equal(scene.data.xpos, xpos)
        pos, quat = scene.object_pose(name)
        R = quat_to_matrix(quat)
        ref, near = [0], []
        syms = obj.symmetry_transforms(max_step_rad=CANDIDATE_STEP_RAD, shape=True)
        for j, S in enumerate(syms[1:], start=1):
            d = poser.place(name, matrix_to_quat(R @ S[:3, :3]), pos + R @ S[:3, 3])
            n = int(np.isin(renderer.segmentation(d), ids).sum())
            if n < FEATURE_MIN_PIXELS:
                ref.append(j)
            if abs(n - FEATURE_MIN_PIXELS) <= 1:
                near.append(j)  # a pixel's edge rounding may flip these
        want = {j for j in ref if j not in near}
        got = {
            j
            for j, S in enumerate(syms)
            if np.min(geodesic_distance(matrix_to_quat(R @ S[:3, :3])[None], gt.equivalent_quats))
            < 1e-6
        }
        assert want <= got <= set(ref) | set(near)
        assert gt.ambiguous == (len(got) > 1)
        assert len(ref) > 1  # the hidden feature leaves look-alike poses
        break
    else:
        pytest.fail(f"no view of {name} hides its feature")
    other = SceneRenderer(scene.model, "perception", 64, 64)
    try:
        with pytest.raises(ValueError, match="poser is of another scene or renderer"):
            view_ground_truth(scene, renderer, name, ScenePoser(scene, other))
    finally:
        other.close()


def test_cube_always_ambiguous_control_never(scene, renderer):
    _place_upright(scene, "cube", (0.0, 0.0), 0.2)
    gt = view_ground_truth(scene, renderer, "cube")
    assert gt.ambiguous and len(gt.equivalent_quats) == 24
    assert np.all(np.isnan(gt.axis))  # several symmetry axes: no single ambiguity axis
    _place_upright(scene, "asym_bracket", (0.0, 0.0), 0.2)
    gt = view_ground_truth(scene, renderer, "asym_bracket")
    assert not gt.ambiguous and len(gt.equivalent_quats) == 1


def test_part_two_sym_has_one_twin_and_an_axis(scene, renderer):
    _place_upright(scene, "part_two_sym", (0.0, 0.0), 0.0)
    gt = view_ground_truth(scene, renderer, "part_two_sym")
    assert gt.ambiguous and len(gt.equivalent_quats) == 2
    assert np.linalg.norm(gt.axis) == pytest.approx(1.0)
    assert float(
        geodesic_distance(gt.equivalent_quats[0], gt.equivalent_quats[1])
    ) == pytest.approx(np.pi)


def test_renderer_rejects_bad_sizes(scene):
    with pytest.raises(ValueError, match=r"image size must be within 16\.\.1024 px, got 8x8"):
        SceneRenderer(scene.model, "perception", 8, 8)
