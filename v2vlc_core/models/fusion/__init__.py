"""Fusion stage: the baseline fusion modules, V2VAM with its criss-cross attention, and the registry by name."""
