# AveFuse: mean of all agents' features, then a 1x1 conv (the paper's baseline)
base: cpu_base.yaml
name: cpu_avefuse
description: "AveFuse: mean of all agents' features, then a 1x1 conv (the paper's baseline)"
fusion: {method: avefuse, uncertainty: false}
