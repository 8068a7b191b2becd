"""Pictures: bird's-eye views of scenes and detections (matplotlib, Agg backend)."""

from ..errors import V2VLCError


class VizUnavailableError(V2VLCError):
    """matplotlib (the ``viz`` extra) is not installed."""


def pyplot():
    """``matplotlib.pyplot`` on the file-only Agg backend (pictures are written, never shown).

    The one place the pictures import matplotlib, an optional dependency (``pip install
    'v2vlc_core[viz]'``): without it, a clear error instead of an ImportError traceback."""
    try:
        import matplotlib
    except ImportError:
        raise VizUnavailableError("pictures need matplotlib: pip install 'v2vlc_core[viz]' "
                                  "(make setup installs it)") from None
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt
