"""UMI (Universal Manipulation Interface) replay buffers <-> this project's dual-robot datasets.

* :func:`import_umi` (``hclm-import-umi``): a UMI ``dataset.zarr.zip`` -> a LeRobotDataset v3 in the
  schema ``hclm-record`` writes, both frames (BW with ``T_ref`` implied from robot 1's first
  gripper pose when there is no base, and W), 20 Hz, low-pass filtered, no environment state;
* :func:`export_umi` (``hclm-import-umi --export-to``): a recorded dataset -> a UMI replay buffer,
  optionally without the robots' bases, as a handheld recording would be.

:mod:`.layout` describes the buffer's keys, :mod:`.convert` the frames and conversions (UMI's TCP
frame, gripper width, gravity levelling, ``T_ref`` without a base, resampling).
"""

from hclm_lerobot.datasets.umi.convert import GripperWidthMap, nominal_gripper_in_base
from hclm_lerobot.datasets.umi.exporter import UmiExportConfig, export_umi, parse_episodes
from hclm_lerobot.datasets.umi.importer import (
    DEFAULT_ROBOT_MAP,
    DEMO_LOWPASS_CUTOFF_HZ,
    DEMO_LOWPASS_ORDER,
    UMI_FPS_HZ,
    UmiImportConfig,
    UmiImportSummary,
    import_umi,
    parse_robot_map,
)
from hclm_lerobot.datasets.umi.layout import JPEGXL_AVAILABLE, ReplayBuffer, open_replay_buffer, write_replay_buffer

__all__ = [
    "DEFAULT_ROBOT_MAP",
    "DEMO_LOWPASS_CUTOFF_HZ",
    "DEMO_LOWPASS_ORDER",
    "JPEGXL_AVAILABLE",
    "UMI_FPS_HZ",
    "GripperWidthMap",
    "ReplayBuffer",
    "UmiExportConfig",
    "UmiImportConfig",
    "UmiImportSummary",
    "export_umi",
    "import_umi",
    "nominal_gripper_in_base",
    "open_replay_buffer",
    "parse_episodes",
    "parse_robot_map",
    "write_replay_buffer",
]
