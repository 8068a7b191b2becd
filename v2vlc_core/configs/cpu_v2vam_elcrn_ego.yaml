# The capacity-matched ego-only control of the default: cpu_v2vam_elcrn's architecture, init and
# schedule, but the model never sees a CAV (fusion.cavs: false; the cooperative ground truth is
# unchanged). Its AP is what the default's extra ego-side layers give without cooperation.
base: cpu_v2vam_elcrn.yaml
name: cpu_v2vam_elcrn_ego
description: "Capacity-matched ego-only control: the default's architecture trained without CAVs"
fusion: {cavs: false}
