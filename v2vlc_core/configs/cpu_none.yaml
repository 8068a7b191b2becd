# No Fusion: the ego's own feature only
base: cpu_base.yaml
name: cpu_none
description: "No Fusion: the ego's own feature only"
fusion: {method: none, uncertainty: false}
