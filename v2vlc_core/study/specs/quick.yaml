# The quick profile of study v2: one seed, shorter fusion schedules, and only the rows that show
# Tables I and II's direction (No Fusion; Scheme I V2VAM and F-Cooper collapse under Lossy;
# Scheme II V2VAM, V2VAM+LCRN and ours hold up). Its pretraining is the v2 study's seed-0
# pretraining, adopted from the committed records (`reuse`: the same run, so the same identity:
# data, splits, epochs, schedule), not a weaker one of its own: with an 8-epoch pretraining on 300
# frames the earlier profile supported 3 of its 8 claims. This one: 43 min from a fresh clone on
# the 2-core VM, 5 of 8 supported, none contradicted, 3 ties at AP@0.7 or held-out (README).
name: quick
description: "Tables I and II's direction in about an hour (1 seed, v2's pretraining, 5 fusion epochs)"
reuse: [v2]
data:
  root: data/study2
  seed: 0
  splits: {train: [100, 10], validate: [8, 10], test: [10, 20], test_heldout: [10, 20]}
out: runs/study_quick
records: runs/study_quick/records
seeds: [0]
# exactly v2's: otherwise it is not the same run and would be trained here (82 min)
pretrain: {config: cpu_none, scheme: ideal, epochs: 12, set: {train.schedule: cosine, train.warmup_epochs: 1}}
fusion:
  epochs: 5
  freeze_encoder: true
  # the encoded training split of v2's seed-0 pretraining, shared with v2's runs (speed only)
  set: {train.schedule: cosine, train.warmup_epochs: 1, train.feature_cache: runs/study2/feature_cache}
eval: {seed: 0, bootstrap: 300, sweep_p: [0.0, 0.3, 0.6, 1.0]}
runs:
  - {config: cpu_v2vam, scheme: ideal, sweep: true}
  - {config: cpu_fcooper, scheme: ideal}
  - {config: cpu_v2vam, scheme: lossy}
  - {config: cpu_v2vam_lcrn, scheme: lossy, sweep: true}
  - {config: cpu_v2vam_elcrn, scheme: lossy, sweep: true, init: cpu_v2vam__ideal}
# The direction of Tables I and II, checked by `v2vlc study report quick` against the intervals
claims:
  # Table I: Scheme I helps on the ideal channel and collapses under Lossy
  - {text: "Scheme I V2VAM beats No Fusion on the ideal channel", a: cpu_v2vam__ideal, b: cpu_none__ideal, cell: ideal}
  - {text: "Scheme I V2VAM falls below No Fusion under Lossy", a: cpu_v2vam__ideal, b: cpu_none__ideal, cell: lossy__U, expect: less}
  - {text: "Scheme I F-Cooper falls below No Fusion under Lossy", a: cpu_fcooper__ideal, b: cpu_none__ideal, cell: lossy__U, expect: less}
  # Table II: trained under loss, the models hold up
  - {text: "Scheme II V2VAM beats Scheme I V2VAM under Lossy", a: cpu_v2vam__lossy, b: cpu_v2vam__ideal, cell: lossy__U}
  - {text: "Scheme II V2VAM+LCRN beats Scheme I V2VAM under Lossy", a: cpu_v2vam_lcrn__lossy, b: cpu_v2vam__ideal, cell: lossy__U}
  - {text: "Scheme II V2VAM+LCRN beats No Fusion under Lossy", a: cpu_v2vam_lcrn__lossy, b: cpu_none__ideal, cell: lossy__U}
  - {text: "the default beats No Fusion under Lossy", a: cpu_v2vam_elcrn__lossy, b: cpu_none__ideal, cell: lossy__U}
  - {text: "the default gains from the other vehicles under Lossy (vs the same model ego-only)", a: cpu_v2vam_elcrn__lossy, cell: lossy__U, b_cell: ego_only}
