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


# One colour per method in every figure (AP curves, cooperation gains), whatever else is plotted.
METHOD_COLOURS = {
    "cpu_none": "black", "cpu_fcooper": "tab:orange", "cpu_v2vnet": "tab:green", "cpu_attfuse": "teal",
    "cpu_cobevt": "goldenrod", "cpu_v2xvit": "navy",
    "cpu_v2vam": "tab:blue", "cpu_avefuse": "tab:brown", "cpu_v2vam_wo_intra": "tab:pink",
    "cpu_v2vam_wo_inter": "tab:olive", "cpu_avefuse_lcrn": "tab:cyan", "cpu_v2vam_lcrn": "tab:purple",
    "cpu_v2vam_elcrn": "tab:red", "cpu_v2vam_elcrn_ego": "0.45", "cpu_v2vam_elcrn_nounc": "salmon",
    # the packet fine-tunes: a darker or shifted hue of the row each starts from
    "cpu_v2vam_lcrn_packet": "indigo", "cpu_v2vam_elcrn_packet": "maroon", "cpu_v2vam_elcrn_known": "orangered",
    "cpu_v2vam_elcrn_known_mixed": "deeppink", "cpu_v2vam_elcrn_frame_known_mixed": "mediumvioletred",
    # the clean-channel statistics (the defaults and their ablation): hues no other row uses
    "cpu_v2vam_elcrn_cleannorm": "limegreen", "cpu_v2vam_elcrn_nounc_cleannorm": "darkseagreen",
    "cpu_v2vam_elcrn_frame_cleannorm": "darkgreen",
}
_SPARE = ("#1b9e77", "#d95f02", "#7570b3", "#e7298a", "#66a61e", "#e6ab02", "#a6761d")


def method_colour(method: str) -> str:
    """The fixed colour of a method (a config name, with or without a ``__scheme`` suffix); other
    names get a colour from a spare palette chosen by a stable hash of the name."""
    import zlib

    base = str(method).split("__")[0]
    if base in METHOD_COLOURS:
        return METHOD_COLOURS[base]
    return _SPARE[zlib.crc32(base.encode()) % len(_SPARE)]
