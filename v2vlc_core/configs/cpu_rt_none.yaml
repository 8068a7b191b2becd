# No Fusion at the CPU real-time scale: the ego's own feature only (what `make demo` compares the
# runtime's default against, like for like)
base: cpu_rt_base.yaml
name: cpu_rt_none
description: "No Fusion at CPU real-time scale"
fusion: {method: none, uncertainty: false}
