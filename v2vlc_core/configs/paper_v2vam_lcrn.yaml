# The paper's full method at OPV2V scale: LCRN repair + V2VAM (intra + uncertainty-aware inter).
base: paper_base.yaml
name: paper_v2vam_lcrn
description: V2VAM + LCRN at OPV2V scale
fusion: {method: v2vam, intra: true, inter: true, uncertainty: true, passes: 2}
lcrn: {enabled: true}
