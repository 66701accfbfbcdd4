"""One exception root; every message says what was wrong and how to fix it."""


class CrnHilError(Exception):
    """Root of every error crn-hil raises on purpose."""


class ScenarioError(CrnHilError):
    """A scenario file or value is invalid."""


class PolicyError(CrnHilError):
    """An unknown policy id or an invalid policy parameter."""


class RecordingError(CrnHilError):
    """A recording cannot be written or read."""


class TransportError(CrnHilError):
    """The message bus could not be reached or failed."""


class CaptureError(CrnHilError):
    """A SigMF capture cannot be read or used as interference, or an export cannot be written."""


class SchedulerError(CrnHilError):
    """A study cannot run on the Dask scheduler it was sent to."""
