# Ours with known erasures fine-tuned on both channels (issue 13): fine-tuned on the packet channel
# alone, the default forgets Lossy (study v2, seed 0: 0.646 -> 0.27 AP@0.5 under Lossy). Here each
# CAV feature takes the packet channel (as cpu_v2vam_elcrn_known) or Lossy (p ~ U[0,1]), half and
# half, a quarter of either intact; the repair is told the packet rows' erasures and nothing of a
# Lossy row's. Same start, schedule and length as cpu_v2vam_elcrn_known, its control.
base: cpu_v2vam_elcrn_known.yaml
name: cpu_v2vam_elcrn_known_mixed
description: "Ours with known erasures, fine-tuned on Lossy and the packet channel mixed"
channel: {train_mode: mixed, train_packet_share: 0.5}
