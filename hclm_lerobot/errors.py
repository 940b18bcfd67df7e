"""Typed errors. Every error the package raises on purpose derives from :class:`HclmError`."""


class HclmError(Exception):
    """Base class of all hclm_lerobot errors."""


class ConfigError(HclmError, ValueError):
    """A configuration value is invalid (unknown name, out of range, inconsistent periods)."""


class GeometryError(HclmError, ValueError):
    """Bad geometric input: wrong shape, non-finite values, non-unit quaternion."""


class ActionError(HclmError, ValueError):
    """A robot action is malformed: non-finite, wrong length, missing or unknown keys."""


class SolverError(HclmError, RuntimeError):
    """An optimisation (QP or MPC) failed to return a usable solution."""


class SimulationError(HclmError, RuntimeError):
    """The physics became unstable (NaN state, exploding velocities)."""


class AssetError(HclmError, FileNotFoundError):
    """A packaged model file (Go2 MJCF, policy) could not be located on disk."""


class DatasetError(HclmError, ValueError):
    """A dataset is missing, broken, or does not follow the dual-robot schema."""


class LockError(HclmError, RuntimeError):
    """Another process is writing the same output (dataset root, rerun recording)."""


class CheckpointError(HclmError, ValueError):
    """A policy checkpoint is missing a file or has a truncated or malformed one."""
