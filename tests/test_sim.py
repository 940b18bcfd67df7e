"""The dual Go2+ARX5 simulation: model, stepping, cameras, standing and walking with the trained policy."""

import numpy as np
import pytest

from hclm_lerobot.errors import ConfigError, SimulationError
from hclm_lerobot.sim import arx5_params as arx
from hclm_lerobot.sim.camera import FisheyeConfig, FisheyeRemap, fisheye_maps, pinhole_to_fisheye
from hclm_lerobot.sim.render import OffscreenView, RenderQuality
from hclm_lerobot.sim.render_meshes import obj_bytes, parse_obj, reduce_mesh
from hclm_lerobot.sim.scene import WRIST_GEOMGROUP, DualRobotScene, SceneConfig
from hclm_lerobot.wbc.locomotion import LocomotionConfig, make_locomotion

SEPARATED = ((0.0, 0.0, 0.0), (0.0, 1.5, 0.0))


@pytest.fixture(scope="module")
def scene():
    s = DualRobotScene(SceneConfig(arena="kitchen"))
    yield s
    s.close()


def test_scene_has_two_full_robots(scene):
    """Each robot: 12 leg + 6 arm + 2 finger joints, 12 leg motors, 6 arm + 2 finger position actuators."""
    m = scene.model
    assert m.opt.timestep == pytest.approx(0.001)
    for h in scene.robots:
        assert len(h.leg_qpos) == 12 and len(h.arm_qpos) == 6 and len(h.finger_qpos) == 2
        assert all(m.actuator_gaintype[a] == 0 and m.actuator_biastype[a] == 0 for a in h.leg_actuators)  # torque motors
        assert all(m.actuator_biastype[a] == 1 for a in h.arm_actuators)  # position servos
    assert scene.config.substeps_per_tick == 10


def test_wrist_cameras_render_fisheye_images(scene):
    """Both wrist cameras give (128, 128, 3) uint8 fisheye images with black corners (outside the fisheye circle)."""
    scene.reset(SEPARATED)
    for i in (0, 1):
        img = scene.render_wrist(i)
        assert img.shape == (128, 128, 3) and img.dtype == np.uint8
        assert img[0, 0].sum() == 0 and img[-1, -1].sum() == 0
        assert img[64, 64].sum() > 0
    _, _, valid = fisheye_maps(FisheyeConfig())
    assert 0.5 < valid.mean() < 1.0


def test_fisheye_centre_ray_maps_to_render_centre():
    """The principal point of the fisheye samples the centre of the pinhole render (independent projection)."""
    cfg = FisheyeConfig(height=65, width=65)
    mx, my, _ = fisheye_maps(cfg)
    rh, rw = cfg.render_hw
    assert mx[32, 32] == pytest.approx((rw - 1) / 2, abs=1e-3)
    assert my[32, 32] == pytest.approx((rh - 1) / 2, abs=1e-3)


def _kannala_brandt_theta(theta_d: float, k: tuple[float, ...]) -> float:
    """θ with θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸) = θ_d, by bisection (monotone on [0, π/2])."""
    lo, hi = 0.0, np.pi / 2
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if mid * (1 + k[0] * mid**2 + k[1] * mid**4 + k[2] * mid**6 + k[3] * mid**8) < theta_d:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def test_fisheye_maps_match_an_independent_projection():
    """Every 7th output pixel: invert the Kannala–Brandt radius by bisection, project the ray into
    the pinhole render (f = (h/2) / tan(fovy/2)) and compare with fisheye_maps (OpenCV's undistort)."""
    cfg = FisheyeConfig()
    mx, my, valid = fisheye_maps(cfg)
    k = cfg.camera_matrix()
    f, cx, cy = k[0, 0], k[0, 2], k[1, 2]
    rh, rw = cfg.render_hw
    f_render = (rh / 2) / np.tan(np.radians(cfg.render_fovy_deg) / 2)
    checked = 0
    for v in range(0, cfg.height, 7):
        for u in range(0, cfg.width, 7):
            theta_d = np.hypot(u - cx, v - cy) / f
            phi = np.arctan2(v - cy, u - cx)
            theta = _kannala_brandt_theta(theta_d, cfg.distortion)
            inside = theta_d <= np.radians(cfg.fisheye_fov_deg) / 2  # the mask: distorted angle within the half field of view
            x = f_render * np.tan(theta) * np.cos(phi) + (rw - 1) / 2
            y = f_render * np.tan(theta) * np.sin(phi) + (rh - 1) / 2
            inside = inside and 0 <= x <= rw - 1 and 0 <= y <= rh - 1
            assert bool(valid[v, u]) == inside, (u, v)
            if inside:
                assert mx[v, u] == pytest.approx(x, abs=2e-3) and my[v, u] == pytest.approx(y, abs=2e-3), (u, v)
                checked += 1
    assert checked > 200


def _smooth_image(rh: int, rw: int, phase: float) -> np.ndarray:
    yy, xx = np.mgrid[0:rh, 0:rw]
    img = np.stack([127 + 120 * np.sin(xx / 9 + phase), 127 + 120 * np.cos(yy / 7 - phase), 127 + 100 * np.sin((xx + yy) / 13)], -1)
    return img.astype(np.uint8)


def test_fisheye_remap_fixed_point_side_by_side_and_flip_match_the_float_remap():
    """Two views side by side in one bottom-up buffer, remapped in one fixed-point call, equal the
    float-map bilinear remap of each top-down view within one grey level, and black outside the circle."""
    import cv2

    cfg = FisheyeConfig()
    rh, rw = cfg.render_hw
    views = [_smooth_image(rh, rw, 0.0), _smooth_image(rh, rw, 1.3)]
    mx, my, valid = fisheye_maps(cfg)
    buffer = np.ascontiguousarray(np.concatenate(views, axis=1)[::-1])  # OpenGL rows: bottom-up
    out = FisheyeRemap(cfg, n_views=2, bottom_up=True)(buffer)
    assert out.shape == (2, cfg.height, cfg.width, 3) and out.dtype == np.uint8
    for k, view in enumerate(views):
        expected = cv2.remap(view, mx, my, interpolation=cv2.INTER_LINEAR)
        diff = np.abs(out[k].astype(int) - expected)[valid]
        assert diff.max() <= 2 and diff.mean() < 0.6, (k, diff.max(), diff.mean())
        assert np.all(out[k][~valid] == 0)
        assert np.array_equal(pinhole_to_fisheye(view, cfg), FisheyeRemap(cfg, 1, bottom_up=False)(view)[0])
    with pytest.raises(ConfigError):
        FisheyeRemap(cfg, n_views=2)(views[0])


def test_one_pass_wrist_render_equals_separate_renders(scene):
    """render_wrists draws both pinhole views side by side in one framebuffer; each fisheye image
    equals the camera rendered alone (a rare rasterisation tie may move one grey level). The robots
    face different ways, so a headlight left on the first camera would shade the second view wrongly."""
    scene.reset(((0.0, 0.0, 0.0), (0.3, 1.5, 2.5)))
    scene.step(30)
    both = scene.render_wrists()
    for i in (0, 1):
        alone = scene.render_wrist(i)
        diff = np.abs(both[i].astype(int) - alone)
        assert diff.max() <= 1 and diff.mean() < 1e-3, (i, diff.max(), diff.mean())
    assert np.abs(both[0].astype(int) - both[1]).mean() > 1.0  # two different cameras


def test_offscreen_view_leaves_the_model_visual_settings_alone(scene):
    m = scene.model
    before = (m.vis.global_.offwidth, m.vis.global_.offheight, m.vis.quality.offsamples, m.vis.quality.numslices, m.vis.quality.numstacks)
    view = OffscreenView(m, 40, 30, WRIST_GEOMGROUP, RenderQuality(multisamples=0, num_slices=8, num_stacks=4), n_views=3)
    from hclm_lerobot.sim.render import fixed_camera

    pixels = view.render(scene.data, [fixed_camera(h.camera) for h in scene.robots])
    assert pixels.shape == (40, 60, 3)
    view.close()
    after = (m.vis.global_.offwidth, m.vis.global_.offheight, m.vis.quality.offsamples, m.vis.quality.numslices, m.vis.quality.numstacks)
    assert before == after
    with pytest.raises(ConfigError):
        RenderQuality(multisamples=3)


def _uv_sphere_obj(radius: float, n_lat: int, n_lon: int) -> bytes:
    """A UV sphere written like the Go2 exports: every face corner its own 'v' line."""
    lines, k = [], 0
    lat = np.linspace(0, np.pi, n_lat + 1)
    lon = np.linspace(0, 2 * np.pi, n_lon + 1)

    def p(i, j):
        return radius * np.array([np.sin(lat[i]) * np.cos(lon[j]), np.sin(lat[i]) * np.sin(lon[j]), np.cos(lat[i])])

    for i in range(n_lat):
        for j in range(n_lon):
            for tri in ((p(i, j), p(i + 1, j), p(i + 1, j + 1)), (p(i, j), p(i + 1, j + 1), p(i, j + 1))):
                lines += [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in tri]
                lines.append(f"f {k + 1}/{k + 1}/{k + 1} {k + 2}/{k + 2}/{k + 2} {k + 3}/{k + 3}/{k + 3}")
                k += 3
    return ("\n".join(lines) + "\n").encode()


def _volume(v: np.ndarray, f: np.ndarray) -> float:
    """Σ over triangles of det[a, b, c] / 6 (divergence theorem)."""
    return float(np.abs(np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum()) / 6)


def test_reduced_render_mesh_keeps_the_surface():
    """Quadric simplification of a 6,400-triangle sphere (radius R) to 20 %: about 1,280 triangles,
    every vertex within 2.5 % of R from the sphere, the enclosed volume within 3 % of the original's."""
    radius = 0.1
    v, f = parse_obj(_uv_sphere_obj(radius, 40, 80))
    assert f.shape == (6400, 3) and v.shape == (19200, 3)
    welded_v, welded_f = reduce_mesh(v, f, 1.0)
    assert len(welded_v) == 39 * 80 + 2 and len(welded_f) == 6400  # corners merged (39 rings + 2 poles), faces kept
    rv, rf = reduce_mesh(v, f, 0.2)
    assert 1100 <= len(rf) <= 1400
    assert np.all(np.abs(np.linalg.norm(rv, axis=1) - radius) < 0.025 * radius)
    assert _volume(rv, rf) == pytest.approx(_volume(welded_v, welded_f), rel=0.03)
    assert _volume(*parse_obj(obj_bytes(rv, rf))) == pytest.approx(_volume(rv, rf), rel=1e-5)  # round trip
    assert 500 <= len(reduce_mesh(v, f, 0.1)[1]) <= 800


def test_reduced_render_meshes_leave_the_dynamics_bit_identical():
    """The Go2 visual meshes at 10 % of their triangles (the default) against the originals: the
    mesh geoms never collide, inertial arrays are equal and 2 s of physics is bit-identical."""
    import mujoco

    full = DualRobotScene(SceneConfig(render_mesh_keep_fraction=1.0))
    reduced = DualRobotScene(SceneConfig())
    try:
        mf, mr = full.model, reduced.model
        assert mr.nmeshface < 0.15 * mf.nmeshface
        meshes = mf.geom_type == mujoco.mjtGeom.mjGEOM_MESH
        assert meshes.sum() == 66 and mf.geom_contype[meshes].max() == 0 and mf.geom_conaffinity[meshes].max() == 0
        for name in ("body_mass", "body_inertia", "body_ipos", "body_iquat", "geom_contype", "geom_conaffinity", "dof_armature"):
            assert np.array_equal(getattr(mf, name), getattr(mr, name)), name
        assert np.array_equal(mf.geom_size[~meshes], mr.geom_size[~meshes])
        for s in (full, reduced):
            s.reset(SEPARATED)
            s.clear_substep_callbacks()
            s.set_arm_targets(0, arx.Q_NOMINAL + 0.3)
        full.step(200)
        reduced.step(200)
        assert np.array_equal(full.data.qpos, reduced.data.qpos)
        assert np.array_equal(full.data.qvel, reduced.data.qvel)
    finally:
        full.close()
        reduced.close()


@pytest.mark.parametrize("bad", [dict(arena="garage"), dict(physics_dt_s=0.0015, control_dt_s=0.01), dict(render_mesh_keep_fraction=0.0)])
def test_bad_scene_config_raises(bad):
    with pytest.raises(ConfigError):
        SceneConfig(**bad)


@pytest.mark.parametrize("hw", [(0, 128), (128, 5000), (12, 12)])
def test_bad_camera_size_raises(hw):
    with pytest.raises(ConfigError):
        FisheyeConfig(height=hw[0], width=hw[1])


def _settle(scene, locos, seconds=1.0):
    for loco in locos:
        loco.set_twist(np.zeros(3))
    scene.step(int(seconds / scene.config.physics_dt_s))


def test_standing_10s_with_arm_swinging_keeps_height(scene):
    """Standing 10 s with the trained policy, one arm swinging through its range: each base within 2 cm of its start height."""
    scene.reset(SEPARATED)
    scene.clear_substep_callbacks()
    locos = [make_locomotion(scene, i) for i in (0, 1)]
    _settle(scene, locos)
    z0 = np.array([scene.base_pose(i)[0][2] for i in (0, 1)])
    worst = np.zeros(2)
    lo, hi = np.array([-1.2, 0.3, 0.3, -1.2, -1.2, -1.2]), np.array([1.2, 1.8, 1.8, 1.2, 1.2, 1.2])
    for k in range(1000):  # 10 s of 10 ms ticks
        t = k * 0.01
        phase = 0.5 - 0.5 * np.cos(2 * np.pi * t / 5.0)
        scene.set_arm_targets(0, lo + phase * (hi - lo))
        scene.step()
        z = np.array([scene.base_pose(i)[0][2] for i in (0, 1)])
        worst = np.maximum(worst, np.abs(z - z0))
    assert np.all(worst < 0.02), worst
    assert not any(scene.fallen(i) for i in (0, 1))


def test_walking_forward_tracks_velocity(scene):
    """Walking at 0.3 m/s forward with the arm mounted: median velocity error < 0.1 m/s, never falls."""
    scene.reset(SEPARATED)
    scene.clear_substep_callbacks()
    locos = [make_locomotion(scene, i) for i in (0, 1)]
    _settle(scene, locos)
    for loco in locos:
        loco.set_twist(np.array([0.3, 0.0, 0.0]))
    errors = []
    for k in range(600):
        scene.step()
        assert not any(scene.fallen(i) for i in (0, 1))
        if k >= 100:  # after the command's slew and the trim settle
            errors.append([abs(loco.measured_twist()[0] - 0.3) for loco in locos])
    med = np.median(np.array(errors), axis=0)
    assert np.all(med < 0.1), med
    assert scene.base_pose(0)[0][0] > 1.0


def test_ideal_locomotion_follows_twist_exactly(scene):
    """Ideal mode integrates the commanded twist: after the slew, 2 s at 0.2 m/s moves about 0.4 m."""
    scene.reset(SEPARATED)
    scene.clear_substep_callbacks()
    locos = [make_locomotion(scene, i, LocomotionConfig(mode="ideal")) for i in (0, 1)]
    for loco in locos:
        loco.set_twist(np.array([0.2, 0.0, 0.0]))
    scene.step(200)  # slew
    x0 = scene.base_pose(0)[0][0]
    scene.step(2000)
    assert scene.base_pose(0)[0][0] - x0 == pytest.approx(0.4, abs=0.01)


def test_blow_up_is_detected(scene):
    """A non-finite state raises SimulationError instead of silently propagating NaN."""
    scene.reset(SEPARATED)
    scene.clear_substep_callbacks()
    scene.data.qvel[scene.robots[0].arm_dof[0]] = np.nan
    with pytest.raises(SimulationError):
        scene.step()
    scene.reset(SEPARATED)


def test_arm_targets_validated(scene):
    with pytest.raises(ConfigError):
        scene.set_arm_targets(0, np.full(arx.N_ARM, np.nan))
    with pytest.raises(ConfigError):
        scene.set_arm_targets(0, np.zeros(3))


def _swing_arm(scene, k):
    t = k * scene.config.control_dt_s
    scene.set_arm_targets(0, arx.Q_NOMINAL + np.array([0.5 * np.sin(t), 0.3 * np.sin(0.7 * t), 0.3 * np.sin(0.7 * t), 0.4 * np.sin(t), 0.4 * np.sin(t), 0.6 * np.sin(t)]))


@pytest.mark.parametrize("twist, axis, target", [((0.3, 0.0, 0.0), 0, 0.3), ((0.0, 0.0, 0.6), 2, 0.6)])
def test_legged_tracking_with_the_arm_moving(scene, twist, axis, target):
    """Legged locomotion with robot A's arm swinging: median error of 0.5 s averages < 0.1 over 5 s.

    (The instantaneous yaw rate swings with every step; DESIGN.md measures 0.5 s averages.)
    """
    scene.reset(SEPARATED)
    scene.clear_substep_callbacks()
    locos = [make_locomotion(scene, i) for i in (0, 1)]
    _settle(scene, locos)
    for loco in locos:
        loco.set_twist(np.array(twist))
    measured = []
    for k in range(600):
        _swing_arm(scene, k)
        scene.step()
        assert not scene.fallen(0)
        if k >= 100:
            measured.append(locos[0].measured_twist()[axis])
    averages = np.array(measured).reshape(-1, 50).mean(axis=1)  # 0.5 s windows
    errors = np.abs(averages - target)
    assert np.median(errors) < 0.1, errors


def test_torchscript_policy_file_is_accepted(scene, tmp_path):
    """The runner takes any legged-gym-layout policy file: a TorchScript 45 -> 12 net drives the legs."""
    import torch

    from hclm_lerobot.sim.assets import go2_policy_path
    from hclm_lerobot.wbc.locomotion.go2_policy import PolicyNetwork

    net = torch.jit.script(torch.nn.Sequential(torch.nn.Linear(45, 12), torch.nn.Tanh()))
    path = tmp_path / "policy.pt"
    net.save(str(path))
    scene.reset(SEPARATED)
    scene.clear_substep_callbacks()
    loco = make_locomotion(scene, 0, LocomotionConfig(policy_path=path))
    scene.step(50)
    assert loco.network.path == path
    obs = np.linspace(-1, 1, 45)
    expected = net(torch.tensor(obs, dtype=torch.float32)[None]).detach().numpy()[0]
    assert np.allclose(loco.network(obs), expected, atol=1e-6)
    onnx = PolicyNetwork(go2_policy_path())  # the bundled ONNX file given explicitly by path
    assert onnx(np.zeros(45)).shape == (12,)
    with pytest.raises(ConfigError):
        LocomotionConfig(policy_path=tmp_path / "missing.onnx")
