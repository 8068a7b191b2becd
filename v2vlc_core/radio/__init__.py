"""The V2V radio between vehicles as hosts: network namespaces and kernel-shaped links
(:mod:`v2vlc_core.radio.medium`)."""
