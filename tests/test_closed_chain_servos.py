"""Joint impedance in the closed chain (WBCConfig.closed_chain_servo_kp_scale / _kv_scale)."""

from __future__ import annotations

import numpy as np
import pytest

from hclm_lerobot.errors import ConfigError
from hclm_lerobot.sim import arx5_params as arx
from hclm_lerobot.tasks.session import Session, SessionConfig
from hclm_lerobot.wbc.controller import WBCConfig

KP0 = np.array([j.kp_nm_per_rad for j in arx.ARM_JOINTS])
KV0 = np.array([j.kv_nms_per_rad for j in arx.ARM_JOINTS])


def gains(scene, i):
    act = scene.robots[i].arm_actuators
    return scene.model.actuator_gainprm[act, 0].copy(), -scene.model.actuator_biasprm[act, 1], -scene.model.actuator_biasprm[act, 2]


@pytest.fixture(scope="module")
def session():
    wbc = WBCConfig(closed_chain_servo_kp_scale=0.2, closed_chain_servo_kv_scale=0.5)
    s = Session(SessionConfig(task="carrying", locomotion="ideal", render_cameras=False, wbc=wbc))
    yield s
    s.close()


def test_servos_soften_only_while_both_grippers_hold_the_shared_object(session):
    obs = session.reset(0)
    for i in range(2):  # a MuJoCo position servo: gainprm[0] = kp, biasprm[1:3] = (-kp, -kv)
        kp, kp_bias, kv = gains(session.scene, i)
        np.testing.assert_allclose(kp, KP0)
        np.testing.assert_allclose(kp_bias, KP0)
        np.testing.assert_allclose(kv, KV0)
    session.step(obs.ee_pos, obs.ee_quat, np.ones(2), shared_object="rod")
    for i in range(2):
        kp, kp_bias, kv = gains(session.scene, i)
        np.testing.assert_allclose(kp, 0.2 * KP0)
        np.testing.assert_allclose(kp_bias, 0.2 * KP0)
        np.testing.assert_allclose(kv, 0.5 * KV0)
    session.step(obs.ee_pos, obs.ee_quat, np.zeros(2))  # released: nominal again
    np.testing.assert_allclose(gains(session.scene, 0)[0], KP0)
    session.step(obs.ee_pos, obs.ee_quat, np.ones(2), shared_object="rod")
    session.reset(1)  # a new episode starts stiff
    np.testing.assert_allclose(gains(session.scene, 1)[0], KP0)


@pytest.mark.parametrize("bad", [0.0, 1.5, float("nan")])
def test_bad_scales_are_config_errors(bad):
    with pytest.raises(ConfigError):
        WBCConfig(closed_chain_servo_kp_scale=bad)


def test_scene_rejects_bad_scales(session):
    with pytest.raises(ConfigError):
        session.scene.set_arm_servo_scale(0, 2.0, 1.0)
