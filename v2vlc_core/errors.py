"""Error types: every bad input (file, config, message) raises one of these with a message that
names what is wrong and where."""


class V2VLCError(Exception):
    """Base of all errors the project raises for bad input."""


class SceneFormatError(V2VLCError):
    """A scene file (PCD, YAML, folder layout) is missing, corrupt or inconsistent."""


class ConfigError(V2VLCError):
    """A configuration or scenario file has a wrong key, a wrong value or a missing field."""


class BagFormatError(V2VLCError):
    """An MCAP bag cannot be read as a scene bag."""


class CheckpointError(V2VLCError):
    """A checkpoint is missing, corrupt or does not match its config."""


class ResultsFormatError(V2VLCError):
    """A study's results file is missing, not JSON, or lacks the fields the report needs."""
