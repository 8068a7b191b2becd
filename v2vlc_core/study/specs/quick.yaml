# The quick profile of study v2: one seed, 300 of the training frames, shorter schedules, and
# only the rows that show Tables I and II's direction (No Fusion; Scheme I V2VAM and F-Cooper
# collapse under Lossy; Scheme II V2VAM+LCRN and ours hold up). Measured 2026-12-22 on the 2-core
# VM: 37 min from a fresh clone, and 3 of its 8 claims supported - too short to show the
# direction yet (README, Study v2).
name: quick
description: "Tables I and II's direction in about an hour (1 seed, 300 training frames)"
data:
  root: data/study2
  seed: 0
  splits: {train: [100, 10], validate: [8, 10], test: [10, 20], test_heldout: [10, 20]}
  max_train_frames: 300
out: runs/study_quick
records: runs/study_quick/records
seeds: [0]
pretrain: {config: cpu_none, scheme: ideal, epochs: 8, set: {train.schedule: cosine, train.warmup_epochs: 1}}
fusion:
  epochs: 6
  freeze_encoder: true
  # the encoded training split of each frozen encoder, shared by its runs (speed only: not in the records' identity)
  set: {train.schedule: cosine, train.warmup_epochs: 1, train.feature_cache: runs/study_quick/feature_cache}
eval: {seed: 0, bootstrap: 300, sweep_p: [0.0, 0.3, 0.6, 1.0]}
runs:
  - {config: cpu_v2vam, scheme: ideal, sweep: true}
  - {config: cpu_fcooper, scheme: ideal}
  - {config: cpu_fcooper, scheme: lossy}
  - {config: cpu_v2vam_lcrn, scheme: lossy, sweep: true}
  - {config: cpu_v2vam_elcrn, scheme: lossy, sweep: true, init: cpu_v2vam__ideal}
# The direction of Tables I and II, checked by `v2vlc study report quick` against the intervals
claims:
  # Table I: Scheme I helps on the ideal channel and collapses under Lossy
  - {text: "Scheme I V2VAM beats No Fusion on the ideal channel", a: cpu_v2vam__ideal, b: cpu_none__ideal, cell: ideal}
  - {text: "Scheme I V2VAM falls below No Fusion under Lossy", a: cpu_v2vam__ideal, b: cpu_none__ideal, cell: lossy__U, expect: less}
  - {text: "Scheme I F-Cooper falls below No Fusion under Lossy", a: cpu_fcooper__ideal, b: cpu_none__ideal, cell: lossy__U, expect: less}
  # Table II: trained under loss, the models hold up
  - {text: "Scheme II V2VAM+LCRN beats Scheme I V2VAM under Lossy", a: cpu_v2vam_lcrn__lossy, b: cpu_v2vam__ideal, cell: lossy__U}
  - {text: "Scheme II F-Cooper beats Scheme I F-Cooper under Lossy", a: cpu_fcooper__lossy, b: cpu_fcooper__ideal, cell: lossy__U}
  - {text: "Scheme II V2VAM+LCRN beats No Fusion under Lossy", a: cpu_v2vam_lcrn__lossy, b: cpu_none__ideal, cell: lossy__U}
  - {text: "the default beats No Fusion under Lossy", a: cpu_v2vam_elcrn__lossy, b: cpu_none__ideal, cell: lossy__U}
  - {text: "the default gains from the other vehicles under Lossy (vs the same model ego-only)", a: cpu_v2vam_elcrn__lossy, cell: lossy__U, b_cell: ego_only}
