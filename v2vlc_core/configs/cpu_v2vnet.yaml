# V2VNet: pairwise messages + ConvGRU
base: cpu_base.yaml
name: cpu_v2vnet
description: "V2VNet: pairwise messages + ConvGRU"
fusion: {method: v2vnet, uncertainty: false}
