# Ours with clean-channel statistics in the fusion's batch norm: the default (cpu_v2vam_elcrn)
# plus fusion.clean_norm. Why (measured on the default, seeds 0 and 1, held-out split): its AP@0.7
# on the ideal channel (0.473 / 0.441) fell below its own under Lossy (0.538 / 0.548), and
# recomputing only the running statistics of V2VAM's one batch norm on clean training frames
# lifted it to 0.558 / 0.535 (bench/probe_fusion_norm.py) - but cost up to 0.02 AP@0.7 under
# Lossy, where those statistics then normalise damaged frames too. Here the norm keeps both sets:
# the clean one (calibrated after training on the first train.clean_norm_frames training frames)
# for frames whose every CAV the repair finds intact (predicted intact share >=
# fusion.clean_norm_share), the trained one for all others; weights are the default's.
# Study v3 takes the default's own trained weights (init: cpu_v2vam_elcrn__lossy, epochs: 0), so
# the row differs from the default by the statistics alone.
base: cpu_v2vam_elcrn.yaml
name: cpu_v2vam_elcrn_cleannorm
description: "Ours with clean-channel batch-norm statistics for frames that arrive intact"
fusion: {clean_norm: true, clean_norm_share: 0.95}
