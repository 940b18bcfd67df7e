"""The dual-robot dataset schema: layout, state packing, LeRobot v3 round trip, frame views, checks."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np
import pytest

from lerobot.datasets import LeRobotDataset
from lerobot.utils import constants

from hclm_lerobot.datasets import schema
from hclm_lerobot.errors import ConfigError, DatasetError, GeometryError

IMAGE_HW = (32, 32)
ENV_DIM = 7
N_EPISODES = 2
EPISODE_LEN = 5


def _random_state(rng: np.random.Generator, lead: tuple[int, ...] = ()):
    pos = rng.normal(size=(*lead, 2, 3))
    quat = rng.normal(size=(*lead, 2, 4))
    quat /= np.linalg.norm(quat, axis=-1, keepdims=True)
    grip = rng.integers(0, 2, size=(*lead, 2)).astype(float)
    return pos, quat, grip


def _frame(rng: np.random.Generator, features: dict) -> dict:
    """A frame with random values for every schema feature (unit quaternions where they belong)."""
    frame = {"task": "carry the rod"}
    for key, spec in features.items():
        if spec["dtype"] in ("image", "video"):
            frame[key] = rng.integers(0, 256, size=spec["shape"], dtype=np.uint8)
        elif key in (schema.OBS_STATE, schema.ACTION, schema.OBS_STATE_WORLD, schema.ACTION_WORLD):
            frame[key] = schema.state_vector(*_random_state(rng))
        else:
            frame[key] = rng.normal(size=spec["shape"]).astype(np.float32)
    return frame


# --- Layout and constants ------------------------------------------------------------------------
def test_keys_are_lerobots_constants():
    assert schema.OBS_STATE == constants.OBS_STATE
    assert schema.ACTION == constants.ACTION
    assert schema.OBS_ENV_STATE == constants.OBS_ENV_STATE
    assert all(key.startswith(constants.OBS_IMAGES + ".") for key in schema.IMAGE_KEYS)


def test_layout_slices_point_at_their_names():
    names = np.array(schema.STATE_NAMES)
    assert len(names) == schema.STATE_DIM == 16 and schema.ACTION_NAMES == schema.STATE_NAMES
    for r in range(schema.NUM_ROBOTS):
        prefix = f"robot{r + 1}."
        assert list(names[schema.POS_SLICES[r]]) == [prefix + f"ee.{c}" for c in "xyz"]
        assert list(names[schema.QUAT_SLICES[r]]) == [prefix + f"ee.q{c}" for c in "wxyz"]
        assert names[schema.GRIPPER_INDICES[r]] == prefix + "gripper"


# --- state_vector / split_state --------------------------------------------------------------------
@pytest.mark.parametrize("lead", [(), (5,), (3, 4)])
def test_state_round_trip(lead):
    """split_state(state_vector(p, q, g)) == (p, q, g), for any leading batch shape."""
    pos, quat, grip = _random_state(np.random.default_rng(1), lead)
    v = schema.state_vector(pos, quat, grip)
    assert v.shape == (*lead, 16) and v.dtype == np.float32
    back = schema.split_state(v)
    np.testing.assert_allclose(back.pos, pos, atol=1e-6)
    np.testing.assert_allclose(back.quat, quat, atol=1e-6)
    np.testing.assert_array_equal(back.gripper, grip)
    # The packing order is the named layout.
    np.testing.assert_allclose(v[..., schema.QUAT_SLICES[1]], quat[..., 1, :], atol=1e-6)


@pytest.mark.parametrize(
    "pos_shape, quat_shape, grip_shape",
    [((3,), (2, 4), (2,)), ((2, 3), (2, 3), (2,)), ((2, 3), (2, 4), (3,)), ((4, 2, 3), (2, 4), (2,))],
)
def test_state_vector_rejects_bad_shapes(pos_shape, quat_shape, grip_shape):
    quat = np.zeros(quat_shape)
    quat[..., 0] = 1.0
    with pytest.raises(GeometryError):
        schema.state_vector(np.zeros(pos_shape), quat, np.zeros(grip_shape))


def test_state_vector_rejects_non_unit_and_non_finite_values():
    pos, quat, grip = _random_state(np.random.default_rng(2))
    with pytest.raises(GeometryError, match="unit"):
        schema.state_vector(pos, 2.0 * quat, grip)
    pos[0, 1] = np.nan
    with pytest.raises(GeometryError, match="non-finite"):
        schema.state_vector(pos, quat, grip)


def test_split_state_rejects_wrong_length():
    with pytest.raises(DatasetError, match="16"):
        schema.split_state(np.zeros(15))


# --- LeRobotDataset round trip -----------------------------------------------------------------
@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """A tiny dataset written with LeRobotDataset.create and the frames that went in."""
    root = tmp_path_factory.mktemp("schema_ds") / "ds"
    features = schema.dual_robot_features(image_hw=IMAGE_HW, use_videos=False, env_state_dim=ENV_DIM)
    ds = LeRobotDataset.create("local/schema", fps=20, features=features, root=root, use_videos=False)
    rng = np.random.default_rng(3)
    frames = []
    for _ in range(N_EPISODES):
        for _ in range(EPISODE_LEN):
            frame = _frame(rng, features)
            ds.add_frame(frame)
            frames.append(frame)
        ds.save_episode()
    ds.finalize()
    return root, features, frames


def test_features_survive_a_lerobot_dataset_round_trip(written):
    """create -> 2 episodes -> finalize -> reload offline: same schema, same values, valid."""
    root, features, frames = written
    ds = LeRobotDataset("local/schema", root=root)
    assert ds.num_episodes == N_EPISODES and ds.num_frames == N_EPISODES * EPISODE_LEN
    for key, spec in features.items():
        loaded = ds.meta.features[key]
        assert loaded["dtype"] == spec["dtype"], key
        assert tuple(loaded["shape"]) == tuple(spec["shape"]), key
        assert list(loaded["names"]) == list(spec["names"]), key
    schema.validate_dataset_features(ds.meta.features)

    i = EPISODE_LEN + 2  # second episode
    item = ds[i]
    for key in (schema.OBS_STATE, schema.ACTION_WORLD, schema.OBS_T_WORLD_REF, schema.OBS_ENV_STATE):
        np.testing.assert_array_equal(item[key].numpy(), frames[i][key])
    for key in schema.IMAGE_KEYS:
        assert tuple(item[key].shape) == (3, *IMAGE_HW)  # LeRobot returns (c, h, w) floats in [0, 1]
        np.testing.assert_allclose(item[key].numpy().transpose(1, 2, 0) * 255, frames[i][key], atol=0.5)
    assert schema.split_state(item[schema.OBS_STATE].numpy()).quat.shape == (2, 4)


def test_a_frame_view_is_itself_a_valid_dataset(tmp_path):
    """The W view of the features and of a frame can be written as a LeRobot dataset of its own."""
    features = schema.dual_robot_features(image_hw=IMAGE_HW, use_videos=False, env_state_dim=ENV_DIM)
    view = schema.select_frame_features(features, "W")
    ds = LeRobotDataset.create("local/w_view", fps=20, features=view, root=tmp_path / "w", use_videos=False)
    rng = np.random.default_rng(4)
    frame = _frame(rng, features)
    for _ in range(2):
        ds.add_frame(schema.select_frame_features(frame, "W"))
    ds.save_episode()
    ds.finalize()
    item = LeRobotDataset("local/w_view", root=tmp_path / "w")[0]
    np.testing.assert_array_equal(item[schema.OBS_STATE].numpy(), frame[schema.OBS_STATE_WORLD])
    np.testing.assert_array_equal(item[schema.ACTION].numpy(), frame[schema.ACTION_WORLD])


def test_dual_robot_features_format():
    video = schema.dual_robot_features()
    assert {video[k]["dtype"] for k in schema.IMAGE_KEYS} == {"video"}
    assert video[schema.IMAGE_KEYS[0]]["shape"] == (128, 128, 3)
    assert video[schema.OBS_STATE] == {"dtype": "float32", "shape": (16,), "names": list(schema.STATE_NAMES)}
    assert schema.OBS_ENV_STATE not in video
    named = schema.dual_robot_features(env_state_names=["obj.x", "obj.y"])
    assert named[schema.OBS_ENV_STATE_WORLD]["names"] == ["obj.x", "obj.y"]
    with pytest.raises(DatasetError):
        schema.dual_robot_features(image_hw=(0, 32))
    with pytest.raises(DatasetError):
        schema.dual_robot_features(env_state_dim=3, env_state_names=["a"])


# --- Frame views -------------------------------------------------------------------------------
def test_select_frame_features_maps_each_frame_onto_the_standard_keys():
    src = {
        schema.OBS_STATE: "bw_state",
        schema.ACTION: "bw_action",
        schema.OBS_ENV_STATE: "bw_env",
        schema.OBS_STATE_WORLD: "w_state",
        schema.ACTION_WORLD: "w_action",
        schema.OBS_ENV_STATE_WORLD: "w_env",
        schema.OBS_BASE_POSE_WORLD: "bases",
        schema.OBS_T_WORLD_REF: "T",
        "action_is_pad": "bw_pad",
        "action.world_is_pad": "w_pad",
        schema.IMAGE_KEYS[0]: "image",
        "task": "task",
    }
    common = {schema.IMAGE_KEYS[0]: "image", "task": "task"}
    assert schema.select_frame_features(src, "BW") == {
        **common,
        schema.OBS_STATE: "bw_state",
        schema.ACTION: "bw_action",
        schema.OBS_ENV_STATE: "bw_env",
        "action_is_pad": "bw_pad",
    }
    assert schema.select_frame_features(src, "W") == {
        **common,
        schema.OBS_STATE: "w_state",
        schema.ACTION: "w_action",
        schema.OBS_ENV_STATE: "w_env",
        "action_is_pad": "w_pad",
    }


def test_select_frame_features_errors():
    features = schema.dual_robot_features(env_state_dim=ENV_DIM)
    with pytest.raises(ConfigError, match="frame"):
        schema.select_frame_features(features, "world")
    assert schema.select_frame_features(features, "w") == schema.select_frame_features(features, "W")
    no_world_action = {k: v for k, v in features.items() if k != schema.ACTION_WORLD}
    with pytest.raises(DatasetError, match="action.world"):
        schema.select_frame_features(no_world_action, "W")
    only_bw_env = {k: v for k, v in features.items() if k != schema.OBS_ENV_STATE_WORLD}
    with pytest.raises(DatasetError, match="environment"):
        schema.select_frame_features(only_bw_env, "W")
    assert schema.select_frame_features(schema.dual_robot_features(), "W").keys().isdisjoint(
        {schema.OBS_ENV_STATE}
    )


# --- validate_dataset_features -----------------------------------------------------------------
REQUIRED = [
    schema.OBS_STATE,
    schema.ACTION,
    schema.OBS_STATE_WORLD,
    schema.ACTION_WORLD,
    schema.OBS_BASE_POSE_WORLD,
    schema.OBS_T_WORLD_REF,
    *schema.IMAGE_KEYS,
]


@pytest.mark.parametrize("missing", REQUIRED)
def test_missing_key_raises_dataset_error_naming_it(missing):
    features = schema.dual_robot_features(env_state_dim=ENV_DIM)
    del features[missing]
    with pytest.raises(DatasetError, match=missing.replace(".", r"\.")):
        schema.validate_dataset_features(features)


def test_validate_dataset_features_rejects_bad_specs():
    good = schema.dual_robot_features(env_state_dim=ENV_DIM)
    schema.validate_dataset_features(good)
    schema.validate_dataset_features(
        {k: v for k, v in good.items() if k not in schema.IMAGE_KEYS}, require_images=False
    )

    bad_shape = dict(good, **{schema.OBS_STATE: dict(good[schema.OBS_STATE], shape=(14,))})
    with pytest.raises(DatasetError, match="shape"):
        schema.validate_dataset_features(bad_shape)
    swapped = list(schema.STATE_NAMES)
    swapped[0], swapped[1] = swapped[1], swapped[0]
    bad_names = dict(good, **{schema.ACTION: dict(good[schema.ACTION], names=swapped)})
    with pytest.raises(DatasetError, match="names"):
        schema.validate_dataset_features(bad_names)
    one_env = {k: v for k, v in good.items() if k != schema.OBS_ENV_STATE_WORLD}
    with pytest.raises(DatasetError, match="environment_state"):
        schema.validate_dataset_features(one_env)
    cam = schema.IMAGE_KEYS[1]
    unnamed_cam = dict(good, **{cam: dict(good[cam], names=None)})
    with pytest.raises(DatasetError, match="names"):
        schema.validate_dataset_features(unnamed_cam)
    small_cam = dict(good, **{cam: dict(good[cam], shape=(64, 64, 3))})
    with pytest.raises(DatasetError, match="same size"):
        schema.validate_dataset_features(small_cam)
