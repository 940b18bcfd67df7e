"""UMI replay buffers: export of a recording, import into the dual-robot dataset, conversions, bad input.

A tiny recording (2 episodes x 30 steps, ideal locomotion, 32x32 PNG images) is exported to UMI's
layout and imported back: the import reproduces the recording's BW state and action to 1e-6 and
its images within JPEG-XL's loss. Buffers written here with zarr directly (not through the
project's writer) check the resampling, the low-pass, the implied T_ref and every bad-input error.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import cv2
import numpy as np
import pytest
import scipy.signal
import zarr
from scipy.spatial.transform import Rotation, Slerp

from lerobot.datasets import LeRobotDataset

from hclm_lerobot.datasets import schema
from hclm_lerobot.datasets.umi import (
    DEMO_LOWPASS_CUTOFF_HZ,
    DEMO_LOWPASS_ORDER,
    JPEGXL_AVAILABLE,
    GripperWidthMap,
    UmiExportConfig,
    UmiImportConfig,
    export_umi,
    import_umi,
    nominal_gripper_in_base,
    parse_robot_map,
    write_replay_buffer,
)
from hclm_lerobot.datasets.umi import convert
from hclm_lerobot.datasets.umi.layout import jpegxl_compressor
from hclm_lerobot.errors import ConfigError, DatasetError
from hclm_lerobot.scripts import import_umi as cli

BIN = Path(sys.executable).parent
ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1"}
CAM = 32
STEPS = 30
REPO = "local/umi_rec"
TOL = 1e-6


# --- helpers ----------------------------------------------------------------------------------------
def _columns(root: Path, repo_id: str) -> dict[str, np.ndarray]:
    ds = LeRobotDataset(repo_id, root=root, video_backend="pyav")
    hf = ds.hf_dataset.with_format(None)
    keys = [k for k in ds.meta.features if ds.meta.features[k]["dtype"] in ("float32", "float64", "int64")]
    out = {k: np.asarray(hf[k]) for k in keys}
    for key in ds.meta.camera_keys:
        out[key] = np.stack([np.asarray(img.convert("RGB")) for img in hf[key]]).astype(np.int64)
    out["_features"] = ds.meta.features
    out["_episodes"] = ds.num_episodes
    return out


def _quat_err(a: np.ndarray, b: np.ndarray) -> float:
    """Largest component error of the quaternion blocks of two (n, 16) arrays, up to sign per quaternion."""
    worst = 0.0
    for s in schema.QUAT_SLICES:
        qa, qb = a[:, s], b[:, s]
        worst = max(worst, float(np.max(np.minimum(np.abs(qa - qb), np.abs(qa + qb)))))
    return worst


def _umi_buffer(
    path: Path,
    n_frames: tuple[int, ...] = (40,),
    fps: float | None = None,
    robots: tuple[int, ...] = (0, 1),
    image_hw: tuple[int, int] = (24, 24),
    compressor_id: str | None = "jpegxl",
    mutate=None,
) -> dict[str, np.ndarray]:
    """A UMI replay buffer written with zarr directly, in UMI's layout; analytic TCP trajectories.

    Gripper i: position p(t) = c_i + v_i t, rotation R(t) = R0_i · Rot(axis_i, w_i t), width w(t) =
    0.08 - 0.05 t / T. Returns the arrays written (``mutate(data)`` may change them first).
    """
    rng = np.random.default_rng(7)
    n = sum(n_frames)
    t = np.concatenate([np.arange(k) for k in n_frames]) / (fps or 60.0)
    data: dict[str, np.ndarray] = {}
    for i in robots:
        c = np.array([0.4 + 1.1 * i, 0.1 - 0.2 * i, 0.3])
        v = np.array([0.1, -0.05 + 0.1 * i, 0.02])
        R0 = Rotation.from_euler("zyx", [np.pi * i + 0.2, 0.3, 0.1]) * Rotation.from_matrix(convert.R_EE_TCP)
        axis = np.array([0.2, 0.3, 1.0]) / np.linalg.norm([0.2, 0.3, 1.0])
        R = R0 * Rotation.from_rotvec(np.outer(0.8 * t, axis))
        data[f"robot{i}_eef_pos"] = (c + np.outer(t, v)).astype(np.float32)
        data[f"robot{i}_eef_rot_axis_angle"] = R.as_rotvec().astype(np.float32)
        data[f"robot{i}_gripper_width"] = (0.08 - 0.05 * t / t.max())[:, None].astype(np.float32)
        pose = np.concatenate([data[f"robot{i}_eef_pos"], data[f"robot{i}_eef_rot_axis_angle"]], axis=1).astype(np.float64)
        data[f"robot{i}_demo_start_pose"] = pose.copy()
        data[f"robot{i}_demo_end_pose"] = pose.copy()
        data[f"camera{i}_rgb"] = rng.integers(60, 200, size=(n, *image_hw, 3), dtype=np.uint8)
    if mutate is not None:
        mutate(data)
    store = zarr.storage.ZipStore(path, mode="w")
    root = zarr.create_group(store, zarr_format=2, attributes={} if fps is None else {"fps": fps})
    group = root.create_group("data")
    for key, arr in data.items():
        if key.startswith("camera"):
            from imagecodecs.numcodecs import Jpegxl

            compressor = Jpegxl(level=99) if compressor_id == "jpegxl" else None
            group.create_array(key, shape=arr.shape, dtype=arr.dtype, chunks=(1, *arr.shape[1:]), compressor=compressor)[...] = arr
        else:
            group.create_array(key, shape=arr.shape, dtype=arr.dtype, chunks=arr.shape)[...] = arr
    meta = root.create_group("meta")
    ends = np.cumsum(n_frames).astype(np.int64)
    meta.create_array("episode_ends", shape=ends.shape, dtype=np.int64, chunks=ends.shape)[...] = ends
    store.close()
    if compressor_id not in ("jpegxl", None):  # rewrite the camera's codec id to one nobody registered
        _rewrite_zip(path, "data/camera0_rgb/.zarray", lambda meta: {**meta, "compressor": {"id": compressor_id}})
    return data


def _rewrite_zip(path: Path, member: str, change) -> None:
    with zipfile.ZipFile(path) as z:
        items = [(info, z.read(info)) for info in z.infolist()]
    with zipfile.ZipFile(path, "w") as z:
        for info, payload in items:
            if info.filename == member:
                payload = json.dumps(change(json.loads(payload))).encode()
            z.writestr(info, payload)


def _cfg(inputs, root, **kw) -> UmiImportConfig:
    kw.setdefault("camera_size", CAM)
    kw.setdefault("use_videos", False)
    return UmiImportConfig(inputs=tuple(inputs), root=root, repo_id="local/umi", **kw)


# --- a recording, its export, its import -------------------------------------------------------------
@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("umi")


@pytest.fixture(scope="module")
def recorded(work) -> Path:
    root = work / "recorded"
    out = subprocess.run(
        [str(BIN / "hclm-record"), "--task", "handover_kitchen", "--episodes", "2", "--root", str(root), "--repo-id", REPO,
         "--locomotion", "ideal", "--no-video", "--camera-size", str(CAM), "--max-steps", str(STEPS), "--seed", "2", "--json"],
        capture_output=True, text=True, timeout=600, env=ENV,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    return root


@pytest.fixture(scope="module")
def original(recorded) -> dict:
    return _columns(recorded, REPO)


@pytest.fixture(scope="module")
def exported(recorded, work) -> Path:
    path = work / "with_bases.zarr.zip"
    export_umi(UmiExportConfig(root=recorded, repo_id=REPO, output=path))
    return path


@pytest.fixture(scope="module")
def exported_no_bases(recorded, work) -> Path:
    path = work / "no_bases.zarr.zip"
    export_umi(UmiExportConfig(root=recorded, repo_id=REPO, output=path, remove_bases=True))
    return path


@pytest.fixture(scope="module")
def imported(exported, work) -> Path:
    root = work / "imported"
    import_umi(_cfg([exported], root, lowpass_cutoff_hz=None))
    return root


def test_jpegxl_installs_from_pypi():
    """imagecodecs' PyPI wheel carries JPEG-XL, so the exports use UMI's codec (no raw fallback)."""
    assert JPEGXL_AVAILABLE


@pytest.mark.slow  # the module's recording (hclm-record, about a minute)
def test_export_follows_umis_layout(exported, original):
    store = zarr.storage.ZipStore(exported, mode="r")
    root = zarr.open_group(store, mode="r")
    ends = root["meta/episode_ends"][:]
    assert ends.dtype == np.int64 and ends.tolist() == [STEPS, 2 * STEPS]
    data = root["data"]
    for i in (0, 1):
        assert data[f"robot{i}_eef_pos"].shape == (2 * STEPS, 3) and data[f"robot{i}_eef_pos"].dtype == np.float32
        assert data[f"robot{i}_eef_rot_axis_angle"].shape == (2 * STEPS, 3)
        assert data[f"robot{i}_gripper_width"].shape == (2 * STEPS, 1)
        start = data[f"robot{i}_demo_start_pose"][:]
        pose = np.concatenate([data[f"robot{i}_eef_pos"][:], data[f"robot{i}_eef_rot_axis_angle"][:]], axis=1)
        assert start.shape == (2 * STEPS, 6) and start.dtype == np.float64
        np.testing.assert_allclose(start[:STEPS], np.repeat(pose[:1], STEPS, 0), atol=1e-7)
        np.testing.assert_allclose(data[f"robot{i}_demo_end_pose"][STEPS:], np.repeat(pose[-1:], STEPS, 0), atol=1e-7)
        cam = data[f"camera{i}_rgb"]
        assert cam.shape == (2 * STEPS, CAM, CAM, 3) and cam.dtype == np.uint8 and cam.chunks == (1, CAM, CAM, 3)
    store.close()
    with zipfile.ZipFile(exported) as z:
        compressor = json.loads(z.read("data/camera0_rgb/.zarray"))["compressor"]
        assert len(z.namelist()) == len(set(z.namelist()))  # every zip entry once
    assert compressor["id"] == "imagecodecs_jpegxl" and compressor["level"] == 99
    # only the keyword arguments UMI's own JpegXl codec class accepts
    assert set(compressor) <= {"id", "level", "effort", "distance", "lossless", "decodingspeed", "photometric", "planar",
                               "usecontainer", "index", "keeporientation", "numthreads"}  # fmt: skip
    # the TCP of robot0 is robot 1's EE moved to the fingertips, its z axis along the fingers
    store = zarr.storage.ZipStore(exported, mode="r")
    root = zarr.open_group(store, mode="r")
    p_tcp = root["data/robot0_eef_pos"][:].astype(np.float64)
    R_tcp = Rotation.from_rotvec(root["data/robot0_eef_rot_axis_angle"][:].astype(np.float64))
    store.close()
    state_w = original[schema.OBS_STATE_WORLD]
    R_ee = Rotation.from_quat(state_w[:, [4, 5, 6, 3]])  # scipy: x, y, z, w
    np.testing.assert_allclose(R_tcp.apply([0, 0, 1]), R_ee.apply([1, 0, 0]), atol=1e-6)
    np.testing.assert_allclose(p_tcp, state_w[:, :3] + R_ee.apply([convert.P_EE_TCP_M[0], 0, 0]), atol=1e-6)


@pytest.mark.slow  # the module's recording (hclm-record, about a minute)
def test_import_reproduces_the_recordings_bw_state_and_action(imported, original):
    """Export with bases -> import at the same 20 Hz, filter off (the recording is filtered already)."""
    got = _columns(imported, "local/umi")
    assert got["_episodes"] == original["_episodes"] == 2
    for key in (schema.OBS_STATE, schema.ACTION, schema.OBS_STATE_WORLD, schema.ACTION_WORLD, schema.OBS_T_WORLD_REF):
        np.testing.assert_allclose(got[key], original[key], atol=TOL, rtol=0, err_msg=key)
    np.testing.assert_allclose(got[schema.OBS_BASE_POSE_WORLD], original[schema.OBS_BASE_POSE_WORLD], atol=TOL, rtol=0)
    for key in ("episode_index", "frame_index", "index"):
        np.testing.assert_array_equal(got[key], original[key])
    codec = jpegxl_compressor()  # the export's codec: each frame is one (1, H, W, 3) zarr chunk
    for key in schema.IMAGE_KEYS:
        frames = original[key].astype(np.uint8)
        round_trip = np.stack([np.asarray(codec.decode(codec.encode(f[None]))).reshape(f.shape) for f in frames])
        np.testing.assert_array_equal(got[key], round_trip, err_msg=key)  # the codec is the only loss
        assert np.abs(got[key] - original[key]).mean() < 2.0, key  # and JPEG-XL level 99 is near lossless
    features = got["_features"]
    schema.validate_dataset_features(features)
    assert schema.OBS_ENV_STATE not in features and schema.OBS_ENV_STATE_WORLD not in features
    provenance = json.loads((imported / "meta" / "umi_import.json").read_text())
    assert provenance["inputs"][0]["T_ref_source"].startswith("buffer base poses")
    assert provenance["inputs"][0]["fps_source"] == "buffer" and provenance["config"]["environment_state"] is None


@pytest.mark.slow  # the module's recording (hclm-record, about a minute)
def test_imported_and_recorded_datasets_merge_with_lerobots_tools(recorded, imported, original, work):
    """LeRobot's own ``remove_feature`` + ``merge_datasets`` join a recording and an import (same
    ``robot_type``, same features once the recording's environment state is dropped), frames intact."""
    from lerobot.datasets.dataset_tools import merge_datasets, remove_feature

    rec = LeRobotDataset(REPO, root=recorded, video_backend="pyav")
    imp = LeRobotDataset("local/umi", root=imported, video_backend="pyav")
    assert rec.meta.robot_type == imp.meta.robot_type == schema.DUAL_ROBOT_TYPE
    stripped = remove_feature(
        rec, [schema.OBS_ENV_STATE, schema.OBS_ENV_STATE_WORLD], output_dir=work / "rec_noenv", repo_id="local/rec_noenv"
    )
    merge_datasets([imp, stripped], output_repo_id="local/mixed", output_dir=work / "mixed")
    got = _columns(work / "mixed", "local/mixed")
    assert got["_episodes"] == 4
    n = len(original[schema.OBS_STATE])
    for key in (schema.OBS_STATE, schema.ACTION):
        np.testing.assert_allclose(got[key][n:], original[key], atol=0, rtol=0, err_msg=key)  # the recording, bit for bit
        np.testing.assert_allclose(got[key][:n], original[key], atol=TOL, rtol=0, err_msg=key)  # its import
    assert got["episode_index"].tolist() == np.repeat([0, 1, 2, 3], STEPS).tolist()


@pytest.mark.slow  # the module's recording (hclm-record, about a minute)
def test_import_without_bases_implies_a_level_reference(exported_no_bases, original, work):
    """T_ref = a level base holding robot 1's first gripper pose at the nominal position; W unchanged."""
    root = work / "implied"
    summary = import_umi(_cfg([exported_no_bases], root, lowpass_cutoff_hz=None, use_images=False))
    assert summary.inputs[0]["T_ref_source"].startswith("implied")
    got = _columns(root, "local/umi")
    for key in (schema.OBS_STATE_WORLD, schema.ACTION_WORLD):  # W is the map (level here): the poses as recorded
        np.testing.assert_allclose(got[key][:, schema.POS_SLICES[0]], original[key][:, schema.POS_SLICES[0]], atol=TOL)
        np.testing.assert_allclose(got[key][:, schema.POS_SLICES[1]], original[key][:, schema.POS_SLICES[1]], atol=TOL)
        assert _quat_err(got[key], original[key]) < TOL
    p_be, _ = nominal_gripper_in_base()
    starts = np.flatnonzero(got["frame_index"] == 0)
    for k in starts:
        T = got[schema.OBS_T_WORLD_REF][k].reshape(4, 4).astype(np.float64)
        np.testing.assert_allclose(T[2, :3], [0, 0, 1], atol=TOL)  # yaw only: z axis is gravity's
        np.testing.assert_allclose(T[:3, 2], [0, 0, 1], atol=TOL)
        np.testing.assert_allclose(got[schema.OBS_STATE][k, 0:3], p_be, atol=2 * TOL)  # robot 1 at the nominal position
        # independently: BW = T_ref^-1 T_W_e for both robots
        for s in schema.POS_SLICES:
            p_w = got[schema.OBS_STATE_WORLD][k, s].astype(np.float64)
            np.testing.assert_allclose(got[schema.OBS_STATE][k, s], T[:3, :3].T @ (p_w - T[:3, 3]), atol=2 * TOL)
    # the implied reference differs from the recorded base by the gripper's deviation from nominal only (cm, degrees)
    T_rec = original[schema.OBS_T_WORLD_REF][0].reshape(4, 4)
    T_imp = got[schema.OBS_T_WORLD_REF][0].reshape(4, 4)
    assert np.linalg.norm(T_rec[:3, 3] - T_imp[:3, 3]) < 0.05
    assert np.degrees(Rotation.from_matrix(T_rec[:3, :3].T @ T_imp[:3, :3]).magnitude()) < 5.0


@pytest.mark.slow  # the module's recording (hclm-record, about a minute)
def test_bw_is_invariant_to_a_tilted_map(recorded, original, exported_no_bases, work):
    """A map that is not gravity-aligned (rigid T_map_world with tilt): levelled with the buffer's gravity."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [0.15, -0.1, 0.9]).as_matrix()
    T[:3, 3] = [0.3, -1.2, 0.05]
    tilted = work / "tilted.zarr.zip"
    tilted_bases = work / "tilted_bases.zarr.zip"
    export_umi(UmiExportConfig(root=recorded, repo_id=REPO, output=tilted, remove_bases=True, use_images=False, T_map_world=T))
    export_umi(UmiExportConfig(root=recorded, repo_id=REPO, output=tilted_bases, use_images=False, T_map_world=T))
    level = work / "level_ref"
    import_umi(_cfg([exported_no_bases], level, lowpass_cutoff_hz=None, use_images=False))
    import_umi(_cfg([tilted], work / "tilted_ref", lowpass_cutoff_hz=None, use_images=False))
    import_umi(_cfg([tilted_bases], work / "tilted_bases_ref", lowpass_cutoff_hz=None, use_images=False))
    a = _columns(level, "local/umi")
    b = _columns(work / "tilted_ref", "local/umi")
    c = _columns(work / "tilted_bases_ref", "local/umi")
    for key in (schema.OBS_STATE, schema.ACTION):
        np.testing.assert_allclose(b[key], a[key], atol=4 * TOL, err_msg=key)  # implied T_ref: same BW
        np.testing.assert_allclose(c[key], original[key], atol=4 * TOL, err_msg=key)  # buffer bases: the recording's BW
    # a wrong gravity (the tilted map taken as level) changes BW: the reference is then tilted
    import_umi(_cfg([tilted], work / "wrong_gravity", lowpass_cutoff_hz=None, use_images=False, gravity_map=(0.0, 0.0, -1.0)))
    d = _columns(work / "wrong_gravity", "local/umi")
    assert np.abs(d[schema.OBS_STATE] - a[schema.OBS_STATE]).max() > 1e-2


@pytest.mark.slow  # the module's recording (hclm-record, about a minute)
def test_robot_map_swaps_the_robots(exported, original, work):
    root = work / "swapped"
    import_umi(_cfg([exported], root, lowpass_cutoff_hz=None, use_images=False, robot_map=parse_robot_map("1:1,0:2")))
    got = _columns(root, "local/umi")
    w, o = got[schema.OBS_STATE_WORLD], original[schema.OBS_STATE_WORLD]
    swapped = np.concatenate([o[:, 8:], o[:, :8]], axis=1)
    np.testing.assert_allclose(w[:, schema.POS_SLICES[0]], swapped[:, schema.POS_SLICES[0]], atol=TOL)
    np.testing.assert_allclose(w[:, schema.GRIPPER_INDICES], swapped[:, schema.GRIPPER_INDICES], atol=TOL)
    assert _quat_err(w, swapped) < TOL
    # T_ref is now robot 2's base (buffer robot1) at the first frame
    np.testing.assert_allclose(got[schema.OBS_T_WORLD_REF][0].reshape(4, 4)[:3, 3], original[schema.OBS_BASE_POSE_WORLD][0, 7:10], atol=TOL)


@pytest.mark.slow  # MP4 encoding and decoding
def test_export_reads_video_datasets(tmp_path):
    """An MP4 dataset (an import with videos) exports the frames LeRobot decodes from its videos."""
    _umi_buffer(tmp_path / "b.zarr.zip", n_frames=(30, 24), image_hw=(32, 32))
    import_umi(_cfg([tmp_path / "b.zarr.zip"], tmp_path / "video", use_videos=True))
    export_umi(UmiExportConfig(root=tmp_path / "video", repo_id="local/umi", output=tmp_path / "again.zarr.zip", codec="raw"))
    ds = LeRobotDataset("local/umi", root=tmp_path / "video", video_backend="pyav")
    assert ds.meta.video_keys == list(schema.IMAGE_KEYS)
    store = zarr.storage.ZipStore(tmp_path / "again.zarr.zip", mode="r")
    frames = zarr.open_group(store, mode="r")["data/camera1_rgb"][:]
    store.close()
    assert frames.shape == (len(ds), CAM, CAM, 3)
    for k in (0, 9, 10, len(ds) - 1):  # both episodes, first and last frames
        decoded = np.round(ds[k][schema.IMAGE_KEYS[1]].numpy().transpose(1, 2, 0) * 255.0)
        assert np.abs(frames[k].astype(np.float64) - decoded).max() <= 1.0


# --- conversions against independent computations ---------------------------------------------------
def test_resampling_interpolates_linear_positions_and_slerps_rotations(tmp_path):
    """50 Hz -> 20 Hz (ratio 2.5): constant-velocity motion and constant-rate rotation are reproduced exactly."""
    fps = 50.0
    data = _umi_buffer(tmp_path / "b.zarr.zip", n_frames=(51, 26), fps=fps)
    summary = import_umi(_cfg([tmp_path / "b.zarr.zip"], tmp_path / "out", lowpass_cutoff_hz=None, use_images=False))
    assert summary.frames == (50 * 20 // 50 + 1) + (25 * 20 // 50 + 1)  # 21 + 11
    got = _columns(tmp_path / "out", "local/umi")
    w = got[schema.OBS_STATE_WORLD][:21]
    t_in = np.arange(51) / fps
    t_out = np.arange(21) / 20.0
    for r, i in enumerate((0, 1)):
        pos = data[f"robot{i}_eef_pos"][:51].astype(np.float64)
        rot = Rotation.from_rotvec(data[f"robot{i}_eef_rot_axis_angle"][:51].astype(np.float64))
        p_tcp = np.stack([np.interp(t_out, t_in, pos[:, k]) for k in range(3)], axis=1)
        R_tcp = Slerp(t_in, rot)(t_out)
        R_ee = R_tcp * Rotation.from_matrix(convert.R_EE_TCP.T)
        p_ee = p_tcp - R_ee.apply(convert.P_EE_TCP_M)
        np.testing.assert_allclose(w[:, schema.POS_SLICES[r]], p_ee, atol=2e-6)
        q = w[:, schema.QUAT_SLICES[r]]
        np.testing.assert_allclose(np.abs(np.sum(q[:, [1, 2, 3, 0]] * R_ee.as_quat(), axis=1)), 1.0, atol=1e-6)
        width = np.interp(t_out, t_in, data[f"robot{i}_gripper_width"][:51, 0].astype(np.float64))
        np.testing.assert_allclose(w[:, schema.GRIPPER_INDICES[r]], np.clip((0.08 - width) / 0.08, 0, 1), atol=1e-6)
    # the next-frame action of a buffer without commanded targets
    s, a = got[schema.OBS_STATE][:21], got[schema.ACTION][:21]
    np.testing.assert_array_equal(a[:-1], s[1:])
    np.testing.assert_array_equal(a[-1], s[-1])


def test_a_zarr_directory_with_raw_frames_imports_too(tmp_path):
    """UMI also keeps buffers as ``.zarr`` directories; uncompressed frames need no codec."""
    data = _umi_buffer(tmp_path / "b.zarr.zip", n_frames=(12,))
    write_replay_buffer(tmp_path / "dataset.zarr", data, [12], {"fps": 20}, codec="raw")
    import_umi(_cfg([tmp_path / "dataset.zarr"], tmp_path / "out", use_videos=False))
    got = _columns(tmp_path / "out", "local/umi")
    assert len(got[schema.OBS_STATE]) == 12  # 20 Hz from the buffer's own fps: every frame
    expected = np.stack([cv2.resize(f, (CAM, CAM), interpolation=cv2.INTER_LINEAR) for f in data["camera1_rgb"]])
    np.testing.assert_array_equal(got[schema.IMAGE_KEYS[1]], expected)  # raw frames, resized, PNG: lossless


def test_default_import_low_passes_like_the_recorder(tmp_path):
    from hclm_lerobot.rollout.recorder import LOWPASS_CUTOFF_HZ, LOWPASS_ORDER

    assert (DEMO_LOWPASS_CUTOFF_HZ, DEMO_LOWPASS_ORDER) == (LOWPASS_CUTOFF_HZ, LOWPASS_ORDER)
    def jitter(data):  # 3 mm at 7 Hz on robot 0's x: above the 4 Hz cut-off
        data["robot0_eef_pos"][:, 0] += (0.003 * np.sin(2 * np.pi * 7.0 * np.arange(120) / 60.0)).astype(np.float32)

    _umi_buffer(tmp_path / "b.zarr.zip", n_frames=(120,), mutate=jitter)
    import_umi(_cfg([tmp_path / "b.zarr.zip"], tmp_path / "raw", lowpass_cutoff_hz=None, use_images=False))
    import_umi(_cfg([tmp_path / "b.zarr.zip"], tmp_path / "filtered", use_images=False))
    raw = _columns(tmp_path / "raw", "local/umi")[schema.OBS_STATE].astype(np.float64)
    filt = _columns(tmp_path / "filtered", "local/umi")[schema.OBS_STATE]
    sos = scipy.signal.butter(2, 4.0, fs=20.0, output="sos")
    for s in schema.POS_SLICES:
        expected = scipy.signal.sosfiltfilt(sos, raw[:, s], axis=0)  # scipy's defaults: odd padding, 9 samples
        np.testing.assert_allclose(filt[:, s], expected, atol=2e-6)
    np.testing.assert_array_equal(filt[:, schema.GRIPPER_INDICES], raw[:, schema.GRIPPER_INDICES].astype(np.float32))
    assert np.abs(filt[:, 0] - raw[:, 0]).max() > 1e-3  # the jitter is gone


def test_tcp_frame_and_gripper_width_conversions():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(5, 3))
    q = Rotation.random(5, random_state=1).as_quat()[:, [3, 0, 1, 2]]
    p_tcp, rv = convert.ee_to_tcp(p, q)
    p2, q2 = convert.tcp_to_ee(p_tcp, Rotation.from_rotvec(rv).as_quat()[:, [3, 0, 1, 2]])
    np.testing.assert_allclose(p2, p, atol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(q2 * q, axis=1)), 1.0, atol=1e-12)
    R_ee = Rotation.from_quat(q[:, [1, 2, 3, 0]])
    R_tcp = Rotation.from_rotvec(rv)
    np.testing.assert_allclose(R_tcp.apply([0, 0, 1]), R_ee.apply([1, 0, 0]), atol=1e-12)  # optical axis along the fingers
    np.testing.assert_allclose(R_tcp.apply([0, 1, 0]), R_ee.apply([0, 0, -1]), atol=1e-12)  # image down: away from the camera
    np.testing.assert_allclose(p_tcp, p + R_ee.apply([0.02, 0, 0]), atol=1e-12)  # fingertips 2 cm past the EE site
    g = GripperWidthMap()
    np.testing.assert_allclose(g.to_command([0.08, 0.04, 0.0, 0.1, -0.01]), [0.0, 0.5, 1.0, 0.0, 1.0])
    np.testing.assert_allclose(g.to_width(g.to_command([0.01, 0.07])), [0.01, 0.07])
    np.testing.assert_array_equal(GripperWidthMap(open_width_m=0.09, closed_below_m=0.06).to_command([0.085, 0.05]), [0.0, 1.0])
    with pytest.raises(ConfigError, match="open_width_m"):
        GripperWidthMap(open_width_m=0.0)


@pytest.mark.parametrize("gravity", [(0.0, 0.0, -1.0), (0.3, -0.2, -0.9), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)])
def test_levelling_rotation_sends_gravity_down(gravity):
    R = convert.levelling_rotation(gravity)
    g = np.asarray(gravity) / np.linalg.norm(gravity)
    np.testing.assert_allclose(R @ g, [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    if g[2] > -1 + 1e-9 and g[2] < 1 - 1e-9:  # smallest rotation: its axis is perpendicular to g and -z
        axis = Rotation.from_matrix(R).as_rotvec()
        assert abs(axis @ g) < 1e-9 and abs(axis[2]) < 1e-9


def test_implied_base_holds_the_gripper_at_the_nominal_pose():
    p_be, q_be = nominal_gripper_in_base()
    R_be = Rotation.from_quat(np.r_[q_be[1:], q_be[:1]])
    p_e = np.array([1.0, 2.0, 0.9])

    def implied(R_e: Rotation):
        pos, quat = convert.implied_base_pose(p_e, R_e.as_quat()[[3, 0, 1, 2]], (p_be, q_be))
        return pos, Rotation.from_quat(quat[[1, 2, 3, 0]]), quat

    # a gripper exactly at the nominal pose of a base with yaw 0.7 gives that base back
    R_wb = Rotation.from_euler("z", 0.7)
    pos, R, quat = implied(R_wb * R_be)
    assert abs(quat[1]) < 1e-12 and abs(quat[2]) < 1e-12  # yaw only
    assert R.as_euler("zyx")[0] == pytest.approx(0.7, abs=1e-12)
    np.testing.assert_allclose(pos, p_e - R_wb.apply(p_be), atol=1e-12)
    # held with a tilt (roll 0.3 about the fingers): still level, the gripper still at p_be in ref
    pos, R, quat = implied(R_wb * R_be * Rotation.from_euler("x", 0.3))
    assert abs(quat[1]) < 1e-12 and abs(quat[2]) < 1e-12
    np.testing.assert_allclose(R.inv().apply(p_e - pos), p_be, atol=1e-12)
    with pytest.raises(DatasetError, match="no heading"):  # the implied base's x axis points straight up
        implied(Rotation.from_euler("y", -np.pi / 2) * R_be)


# --- bad input: one typed error naming the culprit, and nothing written -----------------------------
def _nan_pose(data):
    data["robot1_eef_pos"][25, 1] = np.nan


def _short(data):
    data["robot0_gripper_width"] = data["robot0_gripper_width"][:-3]


def _drop(key):
    return lambda data: data.pop(key)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"mutate": _drop("robot1_eef_rot_axis_angle")}, "'data/robot1_eef_rot_axis_angle' is missing"),
        ({"robots": (0,)}, "'data/robot1_eef_pos' is missing .* needs two grippers"),
        ({"mutate": _short}, "'data/robot0_gripper_width' has 37 rows"),
        ({"n_frames": (20, 20), "mutate": _nan_pose}, "'data/robot1_eef_pos' is NaN/inf in episode 1 at frame 5"),
        ({"compressor_id": "imagecodecs_nope"}, "'data/camera0_rgb' uses codec 'imagecodecs_nope'.*pip install imagecodecs"),
        ({"mutate": _drop("camera1_rgb")}, "'data/camera1_rgb' is missing .*--no-images"),
    ],
    ids=["missing_key", "single_gripper", "mismatched_lengths", "nan_pose", "unknown_codec", "missing_camera"],
)
def test_bad_buffers_raise_one_line_and_write_nothing(tmp_path, kwargs, message):
    path = tmp_path / "bad.zarr.zip"
    _umi_buffer(path, **kwargs)
    out = tmp_path / "out"
    with pytest.raises(DatasetError, match=message) as exc:
        import_umi(_cfg([path], out))
    assert "\n" not in str(exc.value) and str(path) in str(exc.value)
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.zarr.zip"]  # no partial dataset left


def test_bad_config_and_paths(tmp_path):
    with pytest.raises(ConfigError, match="robots 1 and 2"):
        parse_robot_map("0:1,1:1")
    with pytest.raises(ConfigError, match="buffer_gripper:robot"):
        parse_robot_map("0-1")
    with pytest.raises(DatasetError, match="does not exist"):
        import_umi(_cfg([tmp_path / "nope.zarr.zip"], tmp_path / "out"))
    (tmp_path / "not_a_buffer.zip").write_bytes(b"hello")
    with pytest.raises(DatasetError, match="not a zarr replay buffer"):
        import_umi(_cfg([tmp_path / "not_a_buffer.zip"], tmp_path / "out"))
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    with pytest.raises(DatasetError, match="not an empty directory"):
        _cfg([tmp_path / "nope.zarr.zip"], tmp_path / "full")
    _umi_buffer(tmp_path / "b.zarr.zip", fps=30.0)
    with pytest.raises(DatasetError, match="fps=30.0 but --fps-in is 60.0"):
        import_umi(_cfg([tmp_path / "b.zarr.zip"], tmp_path / "out", fps_in_hz=60.0))


@pytest.mark.slow  # an import and two dataset loads (about 3 s)
def test_cli_imports_and_reports_json(tmp_path, capsys):
    _umi_buffer(tmp_path / "b.zarr.zip", n_frames=(30, 31))
    root = tmp_path / "out"
    code = cli.main(["--input", str(tmp_path / "b.zarr.zip"), "--root", str(root), "--repo-id", "local/umi_cli",
                     "--camera-size", "16", "--no-video", "--robot-map", "0:1,1:2", "--json"])  # fmt: skip
    assert code == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["episodes"] == 2 and result["frames"] == 10 + 11  # 60 Hz (UMI's default) -> 20 Hz
    assert result["inputs"][0]["fps_source"] == "UMI default"
    assert result["inputs"][0]["gravity_source"].startswith("assumed")
    ds = LeRobotDataset("local/umi_cli", root=root, video_backend="pyav")
    item = ds[0]
    assert item[schema.IMAGE_KEYS[0]].shape == (3, 16, 16)
    view = schema.select_frame_features(item, "W")
    assert view[schema.OBS_STATE].shape == (16,) and schema.OBS_ENV_STATE not in view
    assert cli.main(["--input", str(tmp_path / "b.zarr.zip"), "--root", str(root), "--repo-id", "local/x"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not an empty directory" in err[0]


@pytest.mark.slow
def test_a_policy_trains_on_an_imported_dataset(exported_no_bases, work):
    """The default policy (images + EE poses, no environment state) trains on an import for a few steps."""
    root = work / "train_data"
    code = cli.main(["--input", str(exported_no_bases), "--root", str(root), "--repo-id", "local/umi_train",
                     "--camera-size", str(CAM), "--no-video"])  # fmt: skip
    assert code == 0
    out_dir = work / "train"
    cmd = [
        str(BIN / "hclm-train"), "--dataset.repo_id=local/umi_train", f"--dataset.root={root}", f"--output_dir={out_dir}",
        "--policy.device=cpu", "--policy.down_dims=[32,64]", "--policy.num_inference_steps=2", "--policy.crop_shape=[28,28]",
        "--steps=2", "--batch_size=2", "--num_workers=0", "--save_freq=2", "--log_freq=1", "--frame", "BW", "--json",
    ]  # fmt: skip
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=ENV)
    assert out.returncode == 0, out.stderr[-4000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["returncode"] == 0 and result["checkpoint"] is not None
    config = json.loads((Path(result["checkpoint"]) / "config.json").read_text())
    assert config["type"] == "hclm_diffusion" and config["use_images"] is True
    assert schema.OBS_ENV_STATE not in config["input_features"]
