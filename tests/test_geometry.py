"""SE(3)/quaternion helpers and the canonical frame, checked against scipy's Rotation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

import hclm_lerobot.geometry as geo
from hclm_lerobot.errors import ConfigError, GeometryError
from hclm_lerobot.geometry import (
    CanonicalFrame,
    Frame,
    frame_transform,
    invert_transform,
    matrix_to_pose,
    matrix_to_quat,
    pose_to_matrix,
    quat_conj,
    quat_error_rotvec,
    quat_from_axis_angle,
    quat_from_rotvec,
    quat_from_yaw,
    quat_inv,
    quat_mul,
    quat_normalize,
    quat_rotate,
    quat_sign_continuous,
    quat_to_matrix,
    quat_to_rotvec,
    quat_to_rpy,
    rpy_to_quat,
    skew,
    slerp,
    yaw_of_quat,
)

N = 200


def _rand_rot(n: int, seed: int) -> Rotation:
    return Rotation.random(n, random_state=seed)


def _q(rot: Rotation) -> np.ndarray:
    return rot.as_quat(scalar_first=True)


def _assert_same_rotation(qa, qb, atol=1e-12):
    """q and -q are one rotation: compare the closer of the two signs."""
    qa, qb = np.asarray(qa), np.asarray(qb)
    d = np.minimum(np.abs(qa - qb).max(axis=-1), np.abs(qa + qb).max(axis=-1))
    assert np.all(d < atol), float(np.max(d))


# --------------------------------------------------------------------------- package surface


def test_every_exported_name_exists():
    """Every name in geometry.__all__ is defined (no stale exports)."""
    for name in geo.__all__:
        assert hasattr(geo, name), name
    assert len(set(geo.__all__)) == len(geo.__all__)


# --------------------------------------------------------------------------- quaternion algebra


def test_quat_to_matrix_matches_scipy():
    """R(q) equals scipy's matrix of the same (w, x, y, z) quaternion."""
    rot = _rand_rot(N, 1)
    np.testing.assert_allclose(quat_to_matrix(_q(rot)), rot.as_matrix(), atol=1e-14)


def test_matrix_to_quat_matches_scipy_and_has_nonnegative_w():
    """matrix_to_quat inverts R(q) up to sign, returns w >= 0, including near-180° rotations."""
    rot = _rand_rot(N, 2)
    # Rotations by ~π about random axes exercise the x/y/z pivots of Shepperd's method.
    axes = np.random.default_rng(3).normal(size=(50, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    near_pi = Rotation.from_rotvec(axes * (np.pi - np.linspace(0, 1e-3, 50))[:, None])
    for r in (rot, near_pi, Rotation.from_rotvec(np.pi * np.eye(3))):
        q = matrix_to_quat(r.as_matrix())
        assert np.all(q[..., 0] >= 0.0)
        _assert_same_rotation(q, _q(r), atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-15)


def test_quat_mul_composes_like_rotations():
    """R(a ⊗ b) = R(a) R(b), and the product matches scipy's composition up to sign."""
    a, b = _rand_rot(N, 4), _rand_rot(N, 5)
    qab = quat_mul(_q(a), _q(b))
    np.testing.assert_allclose(Rotation.from_quat(qab, scalar_first=True).as_matrix(), (a * b).as_matrix(), atol=1e-14)
    _assert_same_rotation(qab, _q(a * b))
    # broadcasting: one quaternion against many
    np.testing.assert_allclose(quat_mul(_q(a)[0], _q(b)), quat_mul(np.repeat(_q(a)[:1], N, 0), _q(b)))


def test_conj_and_inv():
    """q ⊗ q* = identity for unit q; q ⊗ q⁻¹ = identity for any non-zero q."""
    q = _q(_rand_rot(N, 6))
    np.testing.assert_allclose(quat_mul(q, quat_conj(q)), np.tile([1.0, 0, 0, 0], (N, 1)), atol=1e-15)
    p = 3.7 * q
    np.testing.assert_allclose(quat_mul(p, quat_inv(p)), np.tile([1.0, 0, 0, 0], (N, 1)), atol=1e-14)
    with pytest.raises(GeometryError):
        quat_inv(np.zeros(4))


def test_quat_normalize():
    """quat_normalize returns unit quaternions parallel to the input; zero norm is rejected."""
    rng = np.random.default_rng(7)
    q = rng.normal(size=(N, 4)) * rng.uniform(0.1, 10, size=(N, 1))
    qn = quat_normalize(q)
    np.testing.assert_allclose(np.linalg.norm(qn, axis=1), 1.0, atol=1e-15)
    np.testing.assert_allclose(qn * np.linalg.norm(q, axis=1, keepdims=True), q, atol=1e-12)
    with pytest.raises(GeometryError, match="zero"):
        quat_normalize([0.0, 0.0, 0.0, 0.0])


def test_rotvec_round_trip_matches_scipy():
    """exp/log match scipy's from_rotvec/as_rotvec, |r| <= π, including tiny angles."""
    rot = _rand_rot(N, 8)
    rv = rot.as_rotvec()
    np.testing.assert_allclose(quat_to_rotvec(_q(rot)), rv, atol=1e-12)
    _assert_same_rotation(quat_from_rotvec(rv), _q(rot))
    tiny = np.random.default_rng(9).normal(size=(20, 3)) * np.logspace(-12, -5, 20)[:, None]
    np.testing.assert_allclose(quat_from_rotvec(tiny), Rotation.from_rotvec(tiny).as_quat(scalar_first=True), atol=1e-17)
    np.testing.assert_allclose(quat_to_rotvec(quat_from_rotvec(tiny)), tiny, rtol=1e-9, atol=1e-20)
    # -q is the same rotation: the log is the same shortest vector
    np.testing.assert_allclose(quat_to_rotvec(-_q(rot)), rv, atol=1e-12)
    assert np.all(np.linalg.norm(quat_to_rotvec(_q(rot)), axis=1) <= np.pi + 1e-12)


def test_axis_angle_matches_rotvec():
    """quat_from_axis_angle(n, θ) = exp(θ n/|n|), axis of any non-zero length."""
    rng = np.random.default_rng(10)
    axis = rng.normal(size=(N, 3)) * 5
    ang = rng.uniform(-4, 4, size=N)
    expect = Rotation.from_rotvec(axis / np.linalg.norm(axis, axis=1, keepdims=True) * ang[:, None])
    _assert_same_rotation(quat_from_axis_angle(axis, ang), _q(expect))
    with pytest.raises(GeometryError):
        quat_from_axis_angle([0.0, 0.0, 0.0], 1.0)


def test_yaw_helpers_match_scipy():
    """quat_from_yaw is a z rotation; yaw_of_quat is scipy's intrinsic ZYX first angle."""
    yaw = np.linspace(-np.pi + 1e-3, np.pi, 101)
    _assert_same_rotation(quat_from_yaw(yaw), Rotation.from_euler("z", yaw[:, None]).as_quat(scalar_first=True))
    rot = _rand_rot(N, 11)
    np.testing.assert_allclose(yaw_of_quat(_q(rot)), rot.as_euler("ZYX")[:, 0], atol=1e-10)
    np.testing.assert_allclose(yaw_of_quat(quat_from_yaw(yaw)), yaw, atol=1e-12)


def test_quat_rotate_matches_scipy_apply():
    """quat_rotate(q, v) = R(q) v, broadcast over leading dims."""
    rot = _rand_rot(N, 12)
    v = np.random.default_rng(13).normal(size=(N, 3))
    np.testing.assert_allclose(quat_rotate(_q(rot), v), rot.apply(v), atol=1e-13)
    np.testing.assert_allclose(quat_rotate(_q(rot)[0], v), rot[0].apply(v), atol=1e-13)


def test_quat_error_rotvec():
    """exp(r) ⊗ q_current = q_target with the shortest r (scipy's rotvec of Rt Rc⁻¹)."""
    qt, qc = _rand_rot(N, 14), _rand_rot(N, 15)
    r = quat_error_rotvec(_q(qt), _q(qc))
    np.testing.assert_allclose(r, (qt * qc.inv()).as_rotvec(), atol=1e-12)
    _assert_same_rotation(quat_mul(quat_from_rotvec(r), _q(qc)), _q(qt))
    # the sign of either input does not change the error
    np.testing.assert_allclose(quat_error_rotvec(-_q(qt), _q(qc)), r, atol=1e-12)
    np.testing.assert_allclose(quat_error_rotvec(_q(qc), _q(qc)), 0.0, atol=1e-15)


def test_slerp_matches_scipy():
    """slerp equals scipy's Slerp on the shortest arc, q(0) = q0, q(1) ≡ q1, sign-continuous in t."""
    rot = _rand_rot(2, 16)
    q0, q1 = _q(rot)
    t = np.linspace(0.0, 1.0, 21)
    expect = Slerp([0.0, 1.0], rot)(t)
    got = slerp(q0, -q1, t)  # flipped sign: still the shortest arc
    _assert_same_rotation(got, _q(expect), atol=1e-12)
    np.testing.assert_allclose(got[0], q0, atol=1e-15)
    assert np.all(np.sum(got[1:] * got[:-1], axis=1) > 0.0)


def test_quat_sign_continuous():
    """Consecutive dot products become >= 0; each sample is ±itself; the first keeps its sign."""
    rng = np.random.default_rng(17)
    smooth = _q(Rotation.from_rotvec(np.linspace(0, 1, 300)[:, None] * np.array([[0.0, 2.0, 5.0]])))
    flips = rng.choice([-1.0, 1.0], size=(300, 1))
    noisy = smooth * flips
    out = quat_sign_continuous(noisy)
    assert np.all(np.sum(out[1:] * out[:-1], axis=1) >= 0.0)
    np.testing.assert_array_equal(np.abs(out), np.abs(noisy))
    np.testing.assert_array_equal(out[0], noisy[0])
    np.testing.assert_array_equal(out, smooth * flips[0])
    pos = quat_sign_continuous(-smooth, positive_first_w=True)
    np.testing.assert_array_equal(pos, smooth)  # smooth[0] is the identity: w = 1 >= 0


def test_rpy_matches_scipy_zyx():
    """rpy_to_quat gives R = Rz(yaw) Ry(pitch) Rx(roll); quat_to_rpy inverts it away from gimbal lock."""
    rng = np.random.default_rng(18)
    rpy = np.column_stack(
        [rng.uniform(-np.pi, np.pi, N), rng.uniform(-np.pi / 2 + 0.05, np.pi / 2 - 0.05, N), rng.uniform(-np.pi, np.pi, N)]
    )
    expect = Rotation.from_euler("ZYX", rpy[:, ::-1])
    Rz = Rotation.from_euler("z", rpy[:, 2:3]).as_matrix()
    Ry = Rotation.from_euler("y", rpy[:, 1:2]).as_matrix()
    Rx = Rotation.from_euler("x", rpy[:, 0:1]).as_matrix()
    np.testing.assert_allclose(quat_to_matrix(rpy_to_quat(rpy)), Rz @ Ry @ Rx, atol=1e-14)
    _assert_same_rotation(rpy_to_quat(rpy), _q(expect))
    np.testing.assert_allclose(quat_to_rpy(_q(expect)), rpy, atol=1e-10)


# --------------------------------------------------------------------------- transforms


def _rand_transforms(n: int, seed: int) -> np.ndarray:
    T = np.zeros((n, 4, 4))
    T[:, :3, :3] = _rand_rot(n, seed).as_matrix()
    T[:, :3, 3] = np.random.default_rng(seed).uniform(-5, 5, size=(n, 3))
    T[:, 3, 3] = 1.0
    return T


def test_pose_matrix_round_trip_and_inverse():
    """pose_to_matrix/matrix_to_pose invert each other; invert_transform equals np.linalg.inv."""
    T = _rand_transforms(N, 19)
    pos, quat = matrix_to_pose(T)
    assert np.all(quat[:, 0] >= 0)
    np.testing.assert_allclose(pose_to_matrix(pos, quat), T, atol=1e-14)
    np.testing.assert_allclose(invert_transform(T), np.linalg.inv(T), atol=1e-12)
    np.testing.assert_allclose(invert_transform(T) @ T, np.broadcast_to(np.eye(4), T.shape), atol=1e-13)


def test_skew_is_cross_product():
    """S(v) u = v × u and S(v)ᵀ = -S(v)."""
    rng = np.random.default_rng(20)
    v, u = rng.normal(size=(N, 3)), rng.normal(size=(N, 3))
    S = skew(v)
    np.testing.assert_allclose((S @ u[..., None])[..., 0], np.cross(v, u), atol=1e-14)
    np.testing.assert_array_equal(np.swapaxes(S, -1, -2), -S)


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "fn",
    [quat_to_matrix, quat_to_rotvec, yaw_of_quat, quat_to_rpy, lambda q: quat_rotate(q, [1.0, 0, 0])],
)
def test_non_unit_quaternion_rejected(fn):
    """Functions needing a unit quaternion reject |q| off by > 1e-6 and say to call quat_normalize."""
    with pytest.raises(GeometryError, match="quat_normalize"):
        fn([1.0 + 1e-5, 0.0, 0.0, 0.0])
    fn([1.0 + 1e-7, 0.0, 0.0, 0.0])  # within tolerance: accepted


def test_non_unit_quaternion_rejected_by_poses_and_frames():
    """pose_to_matrix, slerp, quat_error_rotvec and CanonicalFrame reject non-unit quaternions."""
    bad = [0.9, 0.0, 0.0, 0.0]
    good = [1.0, 0.0, 0.0, 0.0]
    for call in (
        lambda: pose_to_matrix(np.zeros(3), bad),
        lambda: slerp(good, bad, 0.5),
        lambda: quat_error_rotvec(bad, good),
        lambda: CanonicalFrame.from_base_pose(np.zeros(3), bad),
        lambda: CanonicalFrame.identity().to_canonical(np.zeros(3), bad),
    ):
        with pytest.raises(GeometryError, match="quat_normalize"):
            call()


@pytest.mark.parametrize(
    "call",
    [
        lambda: quat_mul(np.ones(3), np.ones(4)),
        lambda: quat_conj(np.ones((2, 5))),
        lambda: quat_to_matrix([1.0, 0.0, 0.0]),
        lambda: quat_rotate([1.0, 0, 0, 0], [1.0, 0.0]),
        lambda: quat_mul(np.ones((3, 4)), np.ones((2, 4))),
        lambda: matrix_to_quat(np.eye(4)),
        lambda: skew([1.0, 2.0]),
        lambda: pose_to_matrix(np.zeros(2), [1.0, 0, 0, 0]),
        lambda: invert_transform(np.eye(3)),
        lambda: quat_sign_continuous(np.array([1.0, 0, 0, 0])),
        lambda: quat_from_rotvec([[np.nan, 0.0, 0.0]]),
        lambda: quat_mul([np.inf, 0, 0, 0], [1.0, 0, 0, 0]),
        lambda: quat_mul("abcd", [1.0, 0, 0, 0]),
        lambda: matrix_to_quat(np.diag([1.0, 1.0, -1.0])),  # reflection
        lambda: matrix_to_quat(np.eye(3) * 1.01),  # not orthonormal
        lambda: invert_transform(np.vstack([np.eye(4)[:3], [0.0, 0.0, 1.0, 1.0]])),  # not homogeneous
    ],
)
def test_bad_shapes_and_values_rejected(call):
    """Wrong shapes, non-finite values and non-rotations raise GeometryError."""
    with pytest.raises(GeometryError):
        call()


# --------------------------------------------------------------------------- canonical frame


def test_frame_parse():
    """Frame.parse accepts 'bw'/'w' in any case (and Frame members), and rejects anything else."""
    assert Frame.parse("BW") is Frame.BW and Frame.parse(" bw ") is Frame.BW
    assert Frame.parse("W") is Frame.W and Frame.parse("w") is Frame.W
    assert Frame.parse(Frame.W) is Frame.W
    assert str(Frame.BW) == "bw"
    for bad in ("world", "", "b", None, 1):
        with pytest.raises(ConfigError, match="bw"):
            Frame.parse(bad)


def _rand_poses(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.uniform(-3, 3, size=(n, 3)), _q(_rand_rot(n, seed + 1000))


def test_canonical_matches_matrix_definition():
    """to_canonical(p, q) is the pose of T_ref⁻¹ · T_we (computed with np.linalg.inv and scipy)."""
    (pb,), (qb,) = _rand_poses(1, 21)
    pe, qe = _rand_poses(50, 22)
    T_ref = np.eye(4)
    T_ref[:3, :3] = Rotation.from_quat(qb, scalar_first=True).as_matrix()
    T_ref[:3, 3] = pb
    T_we = np.zeros((50, 4, 4))
    T_we[:, :3, :3] = Rotation.from_quat(qe, scalar_first=True).as_matrix()
    T_we[:, :3, 3] = pe
    T_we[:, 3, 3] = 1.0
    expect = np.linalg.inv(T_ref) @ T_we
    cf = CanonicalFrame.from_base_pose(pb, qb)
    np.testing.assert_allclose(cf.T_world_ref, T_ref, atol=1e-15)
    pc, qc = cf.to_canonical(pe, qe)
    np.testing.assert_allclose(pc, expect[:, :3, 3], atol=1e-12)
    np.testing.assert_allclose(Rotation.from_quat(qc, scalar_first=True).as_matrix(), expect[:, :3, :3], atol=1e-12)
    np.testing.assert_allclose(cf.to_canonical_matrix(T_we), expect, atol=1e-12)


def test_canonical_invariant_to_1000_random_world_transforms():
    """For 1000 seeded rigid g, canonical poses of g·T (base and EEs moved) equal those of T to 1e-9."""
    n_g, n_t = 1000, 8
    g_rot = _rand_rot(n_g, 23)
    g_pos = np.random.default_rng(24).uniform(-10, 10, size=(n_g, 3))
    flip = np.random.default_rng(25).choice([-1.0, 1.0], size=(n_g, n_t + 1, 1))  # arbitrary input signs
    for k in range(n_g):
        (pb,), (qb,) = _rand_poses(1, 10 * k)
        pe, qe = _rand_poses(n_t, 10 * k + 1)
        g = g_rot[k]
        # apply g independently (scipy): p' = R_g p + t_g, R' = R_g R
        pb_g = g.apply(pb) + g_pos[k]
        qb_g = _q(g * Rotation.from_quat(qb, scalar_first=True)) * flip[k, 0]
        pe_g = g.apply(pe) + g_pos[k]
        qe_g = _q(g * Rotation.from_quat(qe, scalar_first=True)) * flip[k, 1:]
        cf, cf_g = CanonicalFrame.from_base_pose(pb, qb), CanonicalFrame.from_base_pose(pb_g, qb_g)
        p0, q0 = cf.to_canonical_trajectory(pe, qe)
        p1, q1 = cf_g.to_canonical_trajectory(pe_g, qe_g)
        np.testing.assert_allclose(p1, p0, atol=1e-9)
        np.testing.assert_allclose(q1, q0, atol=1e-9)  # exact, sign included
        # single-pose API: same rotations (its sign follows the input's)
        p2, q2 = cf_g.to_canonical(pe_g, qe_g)
        np.testing.assert_allclose(p2, p0, atol=1e-9)
        _assert_same_rotation(q2, q0, atol=1e-9)
        # matrix API
        T_g = np.eye(4)
        T_g[:3, :3], T_g[:3, 3] = g.as_matrix(), g_pos[k]
        T_we = pose_to_matrix(pe, qe)
        np.testing.assert_allclose(cf_g.to_canonical_matrix(T_g @ T_we), cf.to_canonical_matrix(T_we), atol=1e-9)


def test_canonical_round_trips():
    """from_canonical(to_canonical(x)) == x to 1e-12 for poses, trajectories and matrices, and back."""
    (pb,), (qb,) = _rand_poses(1, 26)
    cf = CanonicalFrame.from_base_pose(pb, qb)
    pe, qe = _rand_poses(100, 27)
    p, q = cf.from_canonical(*cf.to_canonical(pe, qe))
    np.testing.assert_allclose(p, pe, atol=1e-12)
    np.testing.assert_allclose(q, qe, atol=1e-12)  # sign kept exactly
    p, q = cf.to_canonical(*cf.from_canonical(pe, qe))
    np.testing.assert_allclose(p, pe, atol=1e-12)
    np.testing.assert_allclose(q, qe, atol=1e-12)
    # a smooth trajectory in the trajectory convention (sign-continuous, first w >= 0)
    t = np.linspace(0, 2, 100)[:, None]
    traj_q = quat_sign_continuous(_q(Rotation.from_rotvec(t * [[1.0, -2.0, 4.0]])), positive_first_w=True)
    traj_p = np.hstack([np.sin(t), np.cos(t), t])
    p, q = cf.from_canonical_trajectory(*cf.to_canonical_trajectory(traj_p, traj_q))
    np.testing.assert_allclose(p, traj_p, atol=1e-12)
    np.testing.assert_allclose(q, traj_q, atol=1e-12)
    T = _rand_transforms(30, 28)
    np.testing.assert_allclose(cf.from_canonical_matrix(cf.to_canonical_matrix(T)), T, atol=1e-12)


def test_canonical_trajectory_is_sign_continuous():
    """Trajectory outputs have consecutive dot products >= 0 even when input signs jump."""
    cf = CanonicalFrame.from_base_pose([1.0, 2.0, 0.3], _q(_rand_rot(1, 29))[0])
    t = np.linspace(0, 3, 200)[:, None]
    q = _q(Rotation.from_rotvec(t * [[0.5, 1.5, -1.0]])) * np.random.default_rng(30).choice([-1.0, 1.0], size=(200, 1))
    _, qc = cf.to_canonical_trajectory(np.zeros((200, 3)), q)
    assert np.all(np.sum(qc[1:] * qc[:-1], axis=1) >= 0.0)
    assert qc[0, 0] >= 0.0
    with pytest.raises(GeometryError):
        cf.to_canonical_trajectory(np.zeros((3, 3)), q[:4])


def test_world_frame_is_identity():
    """The W frame (and CanonicalFrame.identity) leaves poses and matrices unchanged."""
    (pb,), (qb,) = _rand_poses(1, 31)
    cf_w = frame_transform(Frame.W, pose_to_matrix(pb, qb))
    assert cf_w.is_identity
    np.testing.assert_array_equal(cf_w.T_world_ref, np.eye(4))
    pe, qe = _rand_poses(20, 32)
    p, q = cf_w.to_canonical(pe, qe)
    np.testing.assert_array_equal(p, pe)
    np.testing.assert_allclose(q, qe, rtol=0, atol=1e-15)  # only the unit renormalisation's rounding
    T = _rand_transforms(5, 33)
    np.testing.assert_array_equal(CanonicalFrame.identity().to_canonical_matrix(T), T)
    cf_bw = frame_transform("BW", pose_to_matrix(pb, qb))
    assert not cf_bw.is_identity
    np.testing.assert_allclose(cf_bw.T_world_ref, pose_to_matrix(pb, qb), atol=1e-15)


def test_canonical_frame_rejects_bad_transforms():
    """CanonicalFrame needs one rigid (4, 4) transform; its matrices are read-only."""
    for bad in (np.eye(3), np.stack([np.eye(4)] * 2), np.diag([1.0, 1.0, -1.0, 1.0]), np.full((4, 4), np.nan)):
        with pytest.raises(GeometryError):
            CanonicalFrame(bad)
    cf = CanonicalFrame.identity()
    with pytest.raises(ValueError):
        cf.T_world_ref[0, 3] = 1.0
    with pytest.raises(ConfigError):
        frame_transform("xyz", np.eye(4))
