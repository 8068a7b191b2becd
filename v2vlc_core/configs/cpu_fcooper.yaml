# F-Cooper: element-wise max over agents
base: cpu_base.yaml
name: cpu_fcooper
description: "F-Cooper: element-wise max over agents"
fusion: {method: fcooper, uncertainty: false}
