# AttFuse (OPV2V): per-location self-attention across agents
base: cpu_base.yaml
name: cpu_attfuse
description: "AttFuse (OPV2V): per-location self-attention across agents"
fusion: {method: attfuse, uncertainty: false}
