# Study v3: study v2's rows, splits and seeds on a cooperative shared encoder. Study v2 froze the
# encoder of the No Fusion pretraining (trained for the ego alone) in every fusion run; that capped
# them (seed 0, Scheme I on the ideal channel, twin test: V2VAM 0.680 frozen; F-Cooper 0.472 frozen
# and 0.808 with its encoder trained too). Here, per seed, the No Fusion pretraining (v2's, adopted)
# is followed by Scheme I F-Cooper with its encoder trained too, and every other fusion run starts
# from that: the encoder of a model trained for a fused map, frozen, so the runs keep the frozen
# recipe's cost (each training frame encoded once). In v2 (seed 0) V2VAM on that frozen encoder
# reached 0.809 / 0.617 (`cpu_v2vam__ideal__fcooper_encoder`). Tagged runs measure the recipe:
# `unfrozen` (the encoder trained too, from the No Fusion pretraining) and `e2e` (the paper's
# end-to-end training from scratch).
name: v3
description: "Tables I-IV at CPU scale on a cooperative shared encoder: 1,000 training frames, 3 seeds for the claim rows"
# adopts v2's finished runs where they are the same run (its pretraining, V2VAM unfrozen)
reuse: [v2]
data:
  root: data/study2
  seed: 0
  # co-visibility (share of GT cars seen only through a CAV, CPU-scale range; scenes generate):
  # train 26.6 %, validate 31.2 %, test 25.9 %, test_heldout 25.1 %
  splits: {train: [100, 10], validate: [8, 10], test: [10, 20], test_heldout: [10, 20]}
out: runs/study3
records: docs/study/v3
seeds: [0, 1, 2]
pretrain: {config: cpu_none, scheme: ideal, epochs: 12, set: {train.schedule: cosine, train.warmup_epochs: 1}}
fusion:
  # every fusion run starts from Scheme I F-Cooper (below), encoder frozen, unless its row says otherwise
  init: cpu_fcooper__ideal
  # 30 epochs for Scheme I V2VAM (seed 0): test ideal AP@0.5 +0.017, AP@0.7 +0.002 (README)
  epochs: 10
  freeze_encoder: true
  # the encoded training split of each frozen encoder, shared by its runs (speed only: not in the records' identity)
  set: {train.schedule: cosine, train.warmup_epochs: 1, train.feature_cache: runs/study3/feature_cache}
# repair_p: the fixed Lossy p at which rows with `repair: true` (an LCRN) get their repair quality
eval: {seed: 0, bootstrap: 1000, repair_p: [0.3, 0.7]}
# the packet-channel evaluations of rows with `packet: true` (issue 13): these mean fragment loss
# rates, Bernoulli and bursty (mean burst 8 fragments), 1200-byte fragments, on both test splits
packet: {rates: [0.1, 0.2, 0.4, 0.6], burst: 8, mtu: 1200}
runs:
  # Table I: Scheme I (trained on the ideal channel). F-Cooper first: the cooperative encoder of
  # every other fusion run, trained from the No Fusion pretraining with its encoder (its max has
  # no weights of its own)
  - {config: cpu_fcooper, scheme: ideal, seeds: all, init: pretrain, freeze_encoder: false}
  - {config: cpu_v2vam, scheme: ideal, seeds: all, sweep: true}
  - {config: cpu_attfuse, scheme: ideal}
  - {config: cpu_v2vnet, scheme: ideal}
  - {config: cpu_cobevt, scheme: ideal}
  - {config: cpu_v2xvit, scheme: ideal}
  - {config: cpu_avefuse, scheme: ideal}
  # Table II: Scheme II (trained lossy); the paper's V2VAM+LCRN and ours (the default)
  - {config: cpu_v2vam_lcrn, scheme: lossy, seeds: all, sweep: true, packet: true, repair: true}
  - {config: cpu_v2vam_elcrn, scheme: lossy, seeds: all, sweep: true, init: cpu_v2vam__ideal, packet: true, repair: true}
  - {config: cpu_v2vam_elcrn_ego, scheme: lossy, seeds: all, init: cpu_v2vam__ideal}
  - {config: cpu_fcooper, scheme: lossy, sweep: true}
  - {config: cpu_attfuse, scheme: lossy, sweep: true}
  - {config: cpu_v2vnet, scheme: lossy, sweep: true}
  - {config: cpu_cobevt, scheme: lossy, sweep: true}
  - {config: cpu_v2xvit, scheme: lossy, sweep: true}
  # Table IV: ablation (Scheme II)
  - {config: cpu_avefuse, scheme: lossy, seeds: all, sweep: true}
  - {config: cpu_v2vam_wo_intra, scheme: lossy, seeds: all}
  - {config: cpu_v2vam_wo_inter, scheme: lossy, seeds: all}
  - {config: cpu_v2vam, scheme: lossy, seeds: all, sweep: true}
  - {config: cpu_avefuse_lcrn, scheme: lossy, seeds: all, repair: true}
  # the uncertainty's ablation carries a claim (issue 11: it must earn its place): three seeds too.
  # Seeds 0-1: the default is 0.005 below it at test AP@0.5 (both seeds) and ties elsewhere (README)
  - {config: cpu_v2vam_elcrn_nounc, scheme: lossy, seeds: all, init: cpu_v2vam__ideal, sweep: true, repair: true}
  # packet loss (issue 13): the Lossy-trained rows above fine-tuned on the link's packet channel
  # offline (their configs: per ~ U[0, 0.6] per CAV feature, a quarter intact), the paper's LCRN,
  # ours blind, and ours told the receiver's known erasures (the erasure-aware repair)
  - {config: cpu_v2vam_lcrn_packet, scheme: lossy, init: cpu_v2vam_lcrn__lossy, epochs: 4, packet: true, set: {train.warmup_epochs: 0}}
  - {config: cpu_v2vam_elcrn_packet, scheme: lossy, init: cpu_v2vam_elcrn__lossy, epochs: 4, packet: true, set: {train.warmup_epochs: 0}}
  - {config: cpu_v2vam_elcrn_known, scheme: lossy, init: cpu_v2vam_elcrn__lossy, epochs: 4, packet: true, set: {train.warmup_epochs: 0}}
  # ... and on both channels mixed (the packet-only fine-tunes forget Lossy)
  - {config: cpu_v2vam_elcrn_known_mixed, scheme: lossy, init: cpu_v2vam_elcrn__lossy, epochs: 4, packet: true, set: {train.warmup_epochs: 0}}
  # the recipe's choices, measured (seed 0): the paper's end-to-end training from scratch, and the
  # encoder trained too (from the No Fusion pretraining) for Scheme I V2VAM and for the default
  - {config: cpu_v2vam, scheme: ideal, tag: e2e, init: none, epochs: 12}
  - {config: cpu_v2vam, scheme: ideal, tag: unfrozen, init: pretrain, freeze_encoder: false}
  - {config: cpu_v2vam_elcrn, scheme: lossy, tag: unfrozen, init: cpu_v2vam__ideal__unfrozen, freeze_encoder: false, sweep: true, packet: true, repair: true}
  # Scheme II F-Cooper, AttFuse and AveFuse on the frozen encoder did not train (seed 0): nothing
  # with weights lies between the channel and the head's 1x1 convs (F-Cooper, AttFuse) or only one
  # 1x1 conv (AveFuse), so they can learn no spatial filtering of the noise. The paper trains
  # Scheme II end to end, where the encoder could learn a code that survives a max or a mean of
  # noise: these rows train the encoder too, from Scheme I F-Cooper (in v2, from the No Fusion
  # pretraining, F-Cooper and AveFuse still failed and AttFuse was still rising after 10 epochs).
  # Seed 0 here: AttFuse and F-Cooper fail again (best validation AP@0.5 0.270 at epoch 1, 0.012)
  - {config: cpu_attfuse, scheme: lossy, tag: unfrozen, freeze_encoder: false, sweep: true}
  - {config: cpu_fcooper, scheme: lossy, tag: unfrozen, freeze_encoder: false, sweep: true}
  - {config: cpu_avefuse, scheme: lossy, tag: unfrozen, freeze_encoder: false, sweep: true}
  # a probe of why the paper's Scheme II F-Cooper holds up (0.677) where ours fails: trained and
  # tested under Lossy as the authors' reference code draws it, its generator re-seeded on every
  # call (one p, the same mask and noise at every step and test frame; shared/notes). Seed 0: it
  # fails too (0.007 AP@0.5 on test under that very draw)
  - {config: cpu_fcooper, scheme: lossy, tag: repeat, freeze_encoder: false, repeat: true, set: {channel.train_mode: lossy_repeat}}
  # the default's curriculum with its intact draw per frame instead of per CAV (seed 0): drawn per
  # CAV, a frame's 4 CAVs are all intact 0.25^4 of the time, and on held-out the default's AP@0.7
  # is 0.473 on the ideal channel against 0.538 under Lossy, the loss at p = 0 in the 4-5 agent
  # scenes (README)
  # Seed 0 lifted the ideal-channel AP@0.7 (+0.022 test, held-out 0.473 -> 0.562) and tied or
  # helped elsewhere: a candidate default, so it gets the claim rows' three seeds. Seed 1 did not
  # repeat it (held-out ideal AP@0.7 0.470 against 0.441, under Lossy 0.542): the default keeps
  # the per-CAV draw (README, "On study v3's cooperative encoder")
  - {config: cpu_v2vam_elcrn, scheme: lossy, tag: frame_ideal, seeds: all, init: cpu_v2vam__ideal, set: {channel.train_ideal_unit: frame}, sweep: true}
  # the default with Scheme I V2VAM's fusion and head kept fixed (why: configs/cpu_v2vam_elcrn_keep.yaml).
  # Seed 0: ties the per-frame curriculum on the ideal channel, 0.02-0.05 below it under Lossy
  - {config: cpu_v2vam_elcrn_keep, scheme: lossy, init: cpu_v2vam__ideal, sweep: true, repair: true}
  # the default's own weights with clean-channel statistics in its fusion's batch norm for frames
  # that arrive intact (why: configs/cpu_v2vam_elcrn_cleannorm.yaml); 0 epochs: only the calibration
  - {config: cpu_v2vam_elcrn_cleannorm, scheme: lossy, seeds: all, init: cpu_v2vam_elcrn__lossy, epochs: 0, sweep: true, packet: true}
  # the same for ours without the uncertainty: can the default drop it?
  - {config: cpu_v2vam_elcrn_nounc_cleannorm, scheme: lossy, seeds: all, init: cpu_v2vam_elcrn_nounc__lossy, epochs: 0, sweep: true, packet: true}
  # the per-frame intact curriculum's weights with clean-channel statistics, under their own config
  # (configs/cpu_v2vam_elcrn_frame_cleannorm.yaml), with the repair's statistics: the two changes that
  # lift the held-out ideal-channel AP@0.7, and the shipped default (v2vlc_core/checkpoints/, seed 0).
  # A tagged row (cpu_v2vam_elcrn_cleannorm with channel.train_ideal_unit: frame set, seeds 0 and 1)
  # measured it first; this row reproduced both seeds bit for bit (every evaluation and the matched
  # frames), so that row was dropped
  - {config: cpu_v2vam_elcrn_frame_cleannorm, scheme: lossy, seeds: all, init: cpu_v2vam_elcrn__lossy__frame_ideal, epochs: 0, sweep: true, packet: true, repair: true}
  # the erasure-aware default (configs/cpu_v2vam_elcrn_frame_known_mixed.yaml, shipped since 2026-12-25):
  # the per-frame curriculum's weights fine-tuned on Lossy and the packet channel mixed, as
  # cpu_v2vam_elcrn_known_mixed was from the earlier default's
  - {config: cpu_v2vam_elcrn_frame_known_mixed, scheme: lossy, seeds: all, init: cpu_v2vam_elcrn__lossy__frame_ideal, epochs: 4, sweep: true, packet: true, repair: true, set: {train.warmup_epochs: 0}}
# What the discussion may say, each checked by `v2vlc study report` against the paired intervals
# (rows: config__scheme[__tag]; No Fusion is cpu_none__ideal for both schemes). "The default" in
# these texts is cpu_v2vam_elcrn__lossy, the recipe's first row; "clean-channel statistics" (targets
# "clean statistics: ...") is its weights calibrated, cpu_v2vam_elcrn_cleannorm__lossy, the shipped
# default until the per-frame curriculum's weights with those statistics replaced it
# (cpu_v2vam_elcrn_frame_cleannorm__lossy, "the per-frame default"), itself replaced by its
# erasure-aware fine-tune (cpu_v2vam_elcrn_frame_known_mixed__lossy, "the erasure-aware default",
# targets "erasure-aware per-frame: ..."). Two rows are compared on the training seeds both have.
claims:
  # Table I: Scheme I methods help on the ideal channel and collapse under Lossy (the paper's finding)
  - {text: "Scheme I F-Cooper beats No Fusion on the ideal channel", a: cpu_fcooper__ideal, b: cpu_none__ideal, cell: ideal}
  - {text: "Scheme I AttFuse beats No Fusion on the ideal channel", a: cpu_attfuse__ideal, b: cpu_none__ideal, cell: ideal}
  - {text: "Scheme I V2VNet beats No Fusion on the ideal channel", a: cpu_v2vnet__ideal, b: cpu_none__ideal, cell: ideal}
  - {text: "Scheme I CoBEVT beats No Fusion on the ideal channel", a: cpu_cobevt__ideal, b: cpu_none__ideal, cell: ideal}
  - {text: "Scheme I V2X-ViT beats No Fusion on the ideal channel", a: cpu_v2xvit__ideal, b: cpu_none__ideal, cell: ideal}
  - {text: "Scheme I V2VAM beats No Fusion on the ideal channel", a: cpu_v2vam__ideal, b: cpu_none__ideal, cell: ideal}
  - {text: "Scheme I V2VAM beats Scheme I CoBEVT on the ideal channel (the paper's best vs second best)", a: cpu_v2vam__ideal, b: cpu_cobevt__ideal, cell: ideal}
  - {text: "Scheme I F-Cooper falls below No Fusion under Lossy", a: cpu_fcooper__ideal, b: cpu_none__ideal, cell: lossy__U, expect: less}
  - {text: "Scheme I AttFuse falls below No Fusion under Lossy", a: cpu_attfuse__ideal, b: cpu_none__ideal, cell: lossy__U, expect: less}
  - {text: "Scheme I V2VNet falls below No Fusion under Lossy", a: cpu_v2vnet__ideal, b: cpu_none__ideal, cell: lossy__U, expect: less}
  - {text: "Scheme I CoBEVT falls below No Fusion under Lossy", a: cpu_cobevt__ideal, b: cpu_none__ideal, cell: lossy__U, expect: less}
  - {text: "Scheme I V2X-ViT falls below No Fusion under Lossy", a: cpu_v2xvit__ideal, b: cpu_none__ideal, cell: lossy__U, expect: less}
  - {text: "Scheme I V2VAM falls below No Fusion under Lossy", a: cpu_v2vam__ideal, b: cpu_none__ideal, cell: lossy__U, expect: less}
  # Table II: trained under loss, the paper's method holds up and leads
  - {text: "Scheme II V2VAM+LCRN beats No Fusion under Lossy", a: cpu_v2vam_lcrn__lossy, b: cpu_none__ideal, cell: lossy__U}
  - {text: "Scheme II F-Cooper is above No Fusion under Lossy at AP@0.5", a: cpu_fcooper__lossy, b: cpu_none__ideal, cell: lossy__U, metrics: [ap_50]}
  - {text: "Scheme II AttFuse is above No Fusion under Lossy at AP@0.5", a: cpu_attfuse__lossy, b: cpu_none__ideal, cell: lossy__U, metrics: [ap_50]}
  - {text: "Scheme II F-Cooper with its encoder trained too is above No Fusion under Lossy at AP@0.5", a: cpu_fcooper__lossy__unfrozen, b: cpu_none__ideal, cell: lossy__U, metrics: [ap_50]}
  - {text: "Scheme II AttFuse with its encoder trained too is above No Fusion under Lossy at AP@0.5", a: cpu_attfuse__lossy__unfrozen, b: cpu_none__ideal, cell: lossy__U, metrics: [ap_50]}
  - {text: "Scheme II AveFuse with its encoder trained too is above No Fusion under Lossy at AP@0.5", a: cpu_avefuse__lossy__unfrozen, b: cpu_none__ideal, cell: lossy__U, metrics: [ap_50]}
  - {text: "Scheme II F-Cooper trained under the reference code's repeating Lossy draw is above No Fusion under that draw at AP@0.5", a: cpu_fcooper__lossy__repeat, b: cpu_none__ideal, cell: lossy_repeat__U, b_cell: ideal, metrics: [ap_50]}
  - {text: "Scheme II F-Cooper trained under the reference code's repeating Lossy draw is above No Fusion under the paper's Lossy at AP@0.5", a: cpu_fcooper__lossy__repeat, b: cpu_none__ideal, cell: lossy__U, metrics: [ap_50]}
  - {text: "Scheme II V2VNet is above No Fusion under Lossy at AP@0.5", a: cpu_v2vnet__lossy, b: cpu_none__ideal, cell: lossy__U, metrics: [ap_50]}
  - {text: "Scheme II CoBEVT is above No Fusion under Lossy at AP@0.5", a: cpu_cobevt__lossy, b: cpu_none__ideal, cell: lossy__U, metrics: [ap_50]}
  - {text: "Scheme II V2X-ViT is above No Fusion under Lossy at AP@0.5", a: cpu_v2xvit__lossy, b: cpu_none__ideal, cell: lossy__U, metrics: [ap_50]}
  - {text: "Scheme II V2VAM beats Scheme I V2VAM under Lossy", a: cpu_v2vam__lossy, b: cpu_v2vam__ideal, cell: lossy__U}
  - {text: "Scheme II V2VAM is above No Fusion under Lossy (Table IV: 0.709 against 0.679)", a: cpu_v2vam__lossy, b: cpu_none__ideal, cell: lossy__U}
  - {text: "Scheme II V2VAM+LCRN beats Scheme II F-Cooper under Lossy", a: cpu_v2vam_lcrn__lossy, b: cpu_fcooper__lossy, cell: lossy__U}
  - {text: "Scheme II V2VAM+LCRN beats Scheme II AttFuse under Lossy", a: cpu_v2vam_lcrn__lossy, b: cpu_attfuse__lossy, cell: lossy__U}
  - {text: "Scheme II V2VAM+LCRN beats Scheme II V2VNet under Lossy", a: cpu_v2vam_lcrn__lossy, b: cpu_v2vnet__lossy, cell: lossy__U}
  - {text: "Scheme II V2VAM+LCRN beats Scheme II CoBEVT under Lossy", a: cpu_v2vam_lcrn__lossy, b: cpu_cobevt__lossy, cell: lossy__U}
  - {text: "Scheme II V2VAM+LCRN beats Scheme II V2X-ViT under Lossy", a: cpu_v2vam_lcrn__lossy, b: cpu_v2xvit__lossy, cell: lossy__U}
  # Table IV: each module earns its place (Scheme II, tested Lossy)
  - {text: "V2VAM beats AveFuse", a: cpu_v2vam__lossy, b: cpu_avefuse__lossy, cell: lossy__U}
  - {text: "V2VAM beats V2VAM w/o Intra", a: cpu_v2vam__lossy, b: cpu_v2vam_wo_intra__lossy, cell: lossy__U}
  - {text: "V2VAM beats V2VAM w/o Inter", a: cpu_v2vam__lossy, b: cpu_v2vam_wo_inter__lossy, cell: lossy__U}
  # the paper's Table IV also ranks the two ablations (w/o Intra 0.613 / 0.490, w/o Inter 0.641 / 0.494)
  - {text: "V2VAM w/o Inter beats V2VAM w/o Intra", a: cpu_v2vam_wo_inter__lossy, b: cpu_v2vam_wo_intra__lossy, cell: lossy__U}
  - {text: "LCRN helps AveFuse (AveFuse+LCRN beats AveFuse)", a: cpu_avefuse_lcrn__lossy, b: cpu_avefuse__lossy, cell: lossy__U}
  - {text: "LCRN helps V2VAM (V2VAM+LCRN beats V2VAM)", a: cpu_v2vam_lcrn__lossy, b: cpu_v2vam__lossy, cell: lossy__U}
  - {text: "V2VAM+LCRN beats AveFuse+LCRN", a: cpu_v2vam_lcrn__lossy, b: cpu_avefuse_lcrn__lossy, cell: lossy__U}
  # ours (issue 11): the default uses the other vehicles under loss, against the right controls
  - {text: "the default gains from the other vehicles under Lossy (vs the same model ego-only)", a: cpu_v2vam_elcrn__lossy, cell: lossy__U, b_cell: ego_only}
  - {text: "the default beats the capacity-matched model trained without CAVs under Lossy", a: cpu_v2vam_elcrn__lossy, b: cpu_v2vam_elcrn_ego__lossy, cell: lossy__U}
  - {text: "the default beats the paper's V2VAM+LCRN under Lossy", a: cpu_v2vam_elcrn__lossy, b: cpu_v2vam_lcrn__lossy, cell: lossy__U}
  - {text: "the default's uncertainty helps (vs ours w/o uncertainty)", a: cpu_v2vam_elcrn__lossy, b: cpu_v2vam_elcrn_nounc__lossy, cell: lossy__U}
  - {text: "the paper's V2VAM+LCRN gains from the other vehicles under Lossy", a: cpu_v2vam_lcrn__lossy, cell: lossy__U, b_cell: ego_only}
  - {text: "Scheme I V2VAM gains from the other vehicles on the ideal channel", a: cpu_v2vam__ideal, cell: ideal, b_cell: ego_only}
  - {text: "the default still gains from the other vehicles at p = 0.5", a: cpu_v2vam_elcrn__lossy, cell: lossy__0.5, b_cell: ego_only, splits: [test]}
  # packet loss (issue 13)
  - {text: "the default still gains from the other vehicles at 60 % Bernoulli fragment loss", a: cpu_v2vam_elcrn__lossy, cell: packet_bernoulli__0.6, b_cell: ego_only}
  - {text: "the default beats the paper's V2VAM+LCRN at 20 % Bernoulli fragment loss", a: cpu_v2vam_elcrn__lossy, b: cpu_v2vam_lcrn__lossy, cell: packet_bernoulli__0.2}
  - {text: "fine-tuning on packet loss helps the paper's V2VAM+LCRN at 20 % Bernoulli fragment loss", a: cpu_v2vam_lcrn_packet__lossy, b: cpu_v2vam_lcrn__lossy, cell: packet_bernoulli__0.2}
  - {text: "fine-tuning on packet loss helps ours at 20 % Bernoulli fragment loss", a: cpu_v2vam_elcrn_packet__lossy, b: cpu_v2vam_elcrn__lossy, cell: packet_bernoulli__0.2}
  - {text: "the erasure-aware repair (known erasures) beats its blind control at 20 % Bernoulli fragment loss", a: cpu_v2vam_elcrn_known__lossy, b: cpu_v2vam_elcrn_packet__lossy, cell: packet_bernoulli__0.2}
  - {text: "the erasure-aware repair beats its blind control at 40 % bursty fragment loss", a: cpu_v2vam_elcrn_known__lossy, b: cpu_v2vam_elcrn_packet__lossy, cell: packet_bursty__0.4}
  # issue 13 item 4: the erasure-aware repair next to the paper's LCRN fine-tuned on the same packet loss
  - {text: "the erasure-aware repair beats the paper's V2VAM+LCRN fine-tuned on packet loss at 20 % Bernoulli fragment loss", a: cpu_v2vam_elcrn_known__lossy, b: cpu_v2vam_lcrn_packet__lossy, cell: packet_bernoulli__0.2}
  # a tie with the Lossy-trained default under Lossy and with the packet-only fine-tune on packet
  # loss is what the mixed fine-tune is for
  - {text: "fine-tuned on both channels mixed, ours beats the packet-only fine-tune under Lossy", a: cpu_v2vam_elcrn_known_mixed__lossy, b: cpu_v2vam_elcrn_known__lossy, cell: lossy__U}
  - {text: "fine-tuned on both channels mixed, ours beats the Lossy-trained default under Lossy", a: cpu_v2vam_elcrn_known_mixed__lossy, b: cpu_v2vam_elcrn__lossy, cell: lossy__U}
  - {text: "fine-tuned on both channels mixed, ours beats the packet-only fine-tune at 20 % Bernoulli fragment loss", a: cpu_v2vam_elcrn_known_mixed__lossy, b: cpu_v2vam_elcrn_known__lossy, cell: packet_bernoulli__0.2}
  # the recipe's choices
  - {text: "the frozen cooperative encoder (the recipe) beats the paper's end-to-end training for Scheme I V2VAM", a: cpu_v2vam__ideal, b: cpu_v2vam__ideal__e2e, cell: ideal}
  - {text: "training the encoder too beats the frozen cooperative encoder (Scheme I V2VAM)", a: cpu_v2vam__ideal__unfrozen, b: cpu_v2vam__ideal, cell: ideal}
  - {text: "training the encoder too beats the frozen cooperative encoder (the default, under Lossy)", a: cpu_v2vam_elcrn__lossy__unfrozen, b: cpu_v2vam_elcrn__lossy, cell: lossy__U}
  - {text: "the intact curriculum drawn per frame beats it drawn per CAV on the ideal channel (the default)", a: cpu_v2vam_elcrn__lossy__frame_ideal, b: cpu_v2vam_elcrn__lossy, cell: ideal}
  - {text: "the intact curriculum drawn per frame beats it drawn per CAV under Lossy (the default)", a: cpu_v2vam_elcrn__lossy__frame_ideal, b: cpu_v2vam_elcrn__lossy, cell: lossy__U}
  - {text: "keeping Scheme I V2VAM's fusion and head beats fine-tuning them, on the ideal channel (the default)", a: cpu_v2vam_elcrn_keep__lossy, b: cpu_v2vam_elcrn__lossy, cell: ideal}
  - {text: "keeping Scheme I V2VAM's fusion and head beats fine-tuning them, under Lossy (the default)", a: cpu_v2vam_elcrn_keep__lossy, b: cpu_v2vam_elcrn__lossy, cell: lossy__U}
  - {text: "with Scheme I V2VAM's fusion and head kept, ours gains from the other vehicles under Lossy", a: cpu_v2vam_elcrn_keep__lossy, cell: lossy__U, b_cell: ego_only}
  - {text: "keeping Scheme I V2VAM's fusion and head beats the per-frame intact curriculum on the ideal channel", a: cpu_v2vam_elcrn_keep__lossy, b: cpu_v2vam_elcrn__lossy__frame_ideal, cell: ideal}
  - {text: "the per-frame intact curriculum beats keeping Scheme I V2VAM's fusion and head under Lossy", a: cpu_v2vam_elcrn__lossy__frame_ideal, b: cpu_v2vam_elcrn_keep__lossy, cell: lossy__U}
  # clean-channel statistics for intact frames, on the default's own weights (the difference is those statistics alone)
  - {text: "clean-channel statistics for intact frames beat the default on the ideal channel", a: cpu_v2vam_elcrn_cleannorm__lossy, b: cpu_v2vam_elcrn__lossy, cell: ideal}
  - {text: "clean-channel statistics for intact frames beat the default under Lossy", a: cpu_v2vam_elcrn_cleannorm__lossy, b: cpu_v2vam_elcrn__lossy, cell: lossy__U}
  - {text: "clean-channel statistics beat keeping Scheme I V2VAM's fusion and head, under Lossy", a: cpu_v2vam_elcrn_cleannorm__lossy, b: cpu_v2vam_elcrn_keep__lossy, cell: lossy__U}
  - {text: "keeping Scheme I V2VAM's fusion and head beats clean-channel statistics on the ideal channel", a: cpu_v2vam_elcrn_keep__lossy, b: cpu_v2vam_elcrn_cleannorm__lossy, cell: ideal}
  - {text: "with clean-channel statistics, the uncertainty helps (vs ours w/o uncertainty with them), under Lossy", a: cpu_v2vam_elcrn_cleannorm__lossy, b: cpu_v2vam_elcrn_nounc_cleannorm__lossy, cell: lossy__U}
  - {text: "with clean-channel statistics, the uncertainty helps on the ideal channel", a: cpu_v2vam_elcrn_cleannorm__lossy, b: cpu_v2vam_elcrn_nounc_cleannorm__lossy, cell: ideal}
  - {text: "the per-frame default beats the clean-statistics default on the ideal channel", a: cpu_v2vam_elcrn_frame_cleannorm__lossy, b: cpu_v2vam_elcrn_cleannorm__lossy, cell: ideal}
  - {text: "the per-frame default beats the clean-statistics default under Lossy", a: cpu_v2vam_elcrn_frame_cleannorm__lossy, b: cpu_v2vam_elcrn_cleannorm__lossy, cell: lossy__U}
  - {text: "the per-frame default gains from the other vehicles under Lossy (vs the same model ego-only)", a: cpu_v2vam_elcrn_frame_cleannorm__lossy, cell: lossy__U, b_cell: ego_only}
  - {text: "the per-frame default beats the capacity-matched model trained without CAVs under Lossy", a: cpu_v2vam_elcrn_frame_cleannorm__lossy, b: cpu_v2vam_elcrn_ego__lossy, cell: lossy__U}
  - {text: "the per-frame default beats the paper's V2VAM+LCRN under Lossy", a: cpu_v2vam_elcrn_frame_cleannorm__lossy, b: cpu_v2vam_lcrn__lossy, cell: lossy__U}
  # issue 11's ideal-channel ratio counts gains over each model's own ego-only output, and ours has
  # the stronger ego path (held-out AP@0.7 ego-only 0.474 / 0.463 against Scheme I V2VAM's 0.424 /
  # 0.388, seeds 0 / 1): the absolute comparison on the ideal channel, the one a user meets
  - {text: "the per-frame default beats Scheme I V2VAM on the ideal channel", a: cpu_v2vam_elcrn_frame_cleannorm__lossy, b: cpu_v2vam__ideal, cell: ideal}
  # the erasure-aware default against the per-frame default it was fine-tuned from
  - {text: "the erasure-aware per-frame fine-tune beats the per-frame default at 20 % Bernoulli fragment loss", a: cpu_v2vam_elcrn_frame_known_mixed__lossy, b: cpu_v2vam_elcrn_frame_cleannorm__lossy, cell: packet_bernoulli__0.2}
  - {text: "the erasure-aware per-frame fine-tune beats the per-frame default at 40 % bursty fragment loss", a: cpu_v2vam_elcrn_frame_known_mixed__lossy, b: cpu_v2vam_elcrn_frame_cleannorm__lossy, cell: packet_bursty__0.4}
  - {text: "the erasure-aware per-frame fine-tune beats the per-frame default under Lossy", a: cpu_v2vam_elcrn_frame_known_mixed__lossy, b: cpu_v2vam_elcrn_frame_cleannorm__lossy, cell: lossy__U}
  - {text: "the erasure-aware per-frame fine-tune beats the per-frame default on the ideal channel", a: cpu_v2vam_elcrn_frame_known_mixed__lossy, b: cpu_v2vam_elcrn_frame_cleannorm__lossy, cell: ideal}
  - {text: "the erasure-aware per-frame fine-tune beats the earlier erasure-aware fine-tune at 20 % Bernoulli fragment loss", a: cpu_v2vam_elcrn_frame_known_mixed__lossy, b: cpu_v2vam_elcrn_known_mixed__lossy, cell: packet_bernoulli__0.2}
  # ... and, as the shipped default since, against the controls the per-frame default met
  - {text: "the erasure-aware default gains from the other vehicles under Lossy (vs the same model ego-only)", a: cpu_v2vam_elcrn_frame_known_mixed__lossy, cell: lossy__U, b_cell: ego_only}
  - {text: "the erasure-aware default gains from the other vehicles at 20 % Bernoulli fragment loss (vs the same model ego-only)", a: cpu_v2vam_elcrn_frame_known_mixed__lossy, cell: packet_bernoulli__0.2, b_cell: ego_only}
  - {text: "the erasure-aware default beats the capacity-matched model trained without CAVs under Lossy", a: cpu_v2vam_elcrn_frame_known_mixed__lossy, b: cpu_v2vam_elcrn_ego__lossy, cell: lossy__U}
  - {text: "the erasure-aware default beats the paper's V2VAM+LCRN under Lossy", a: cpu_v2vam_elcrn_frame_known_mixed__lossy, b: cpu_v2vam_lcrn__lossy, cell: lossy__U}
  - {text: "the erasure-aware default beats the paper's V2VAM+LCRN fine-tuned on packet loss at 20 % Bernoulli fragment loss", a: cpu_v2vam_elcrn_frame_known_mixed__lossy, b: cpu_v2vam_lcrn_packet__lossy, cell: packet_bernoulli__0.2}
  - {text: "the erasure-aware default beats Scheme I V2VAM on the ideal channel", a: cpu_v2vam_elcrn_frame_known_mixed__lossy, b: cpu_v2vam__ideal, cell: ideal}
# The issues' numeric targets, each checked per split by `v2vlc study report` (spec.TargetSpec).
targets:
  # issue 16
  - {text: "No Fusion AP@0.5 >= 0.55 (issue 16)", kind: value, a: cpu_none__ideal, at_least: 0.55, splits: [test]}
  - {text: "No Fusion AP@0.7 >= 0.40 (issue 16)", kind: value, a: cpu_none__ideal, at_least: 0.40, splits: [test], metric: ap_70}
  - {text: "Scheme I V2VAM, ideal channel, AP@0.5 >= 0.75 (issue 16)", kind: value, a: cpu_v2vam__ideal, at_least: 0.75, splits: [test]}
  - {text: "Scheme I V2VAM, ideal channel, AP@0.7 >= 0.55 (issue 16)", kind: value, a: cpu_v2vam__ideal, at_least: 0.55, splits: [test], metric: ap_70}
  # issue 11: the default's cooperation under Lossy
  - {text: "the default's gain under Lossy >= 0.10 AP@0.5 (issue 11)", kind: gain, a: cpu_v2vam_elcrn__lossy, cell: lossy__U, at_least: 0.10}
  - {text: "the default's gain under Lossy >= 0.05 AP@0.7 (issue 11)", kind: gain, a: cpu_v2vam_elcrn__lossy, cell: lossy__U, at_least: 0.05, metric: ap_70}
  - {text: "at every fixed p the default is never below its own ego-only output, AP@0.5 (lower bound >= -0.01; issue 11)", kind: gain_floor, a: cpu_v2vam_elcrn__lossy, cells: [lossy__0.0, lossy__0.1, lossy__0.2, lossy__0.3, lossy__0.4, lossy__0.5, lossy__0.6, lossy__0.7, lossy__0.8, lossy__0.9, lossy__1.0], at_least: -0.01, splits: [test]}
  - {text: "at every fixed p the default is never below its own ego-only output, AP@0.7 (issue 11)", kind: gain_floor, a: cpu_v2vam_elcrn__lossy, cells: [lossy__0.0, lossy__0.1, lossy__0.2, lossy__0.3, lossy__0.4, lossy__0.5, lossy__0.6, lossy__0.7, lossy__0.8, lossy__0.9, lossy__1.0], at_least: -0.01, splits: [test], metric: ap_70}
  - {text: "at p = 0.3 the default keeps >= 70 % of its ideal-channel gain, AP@0.5 (issue 11)", kind: gain_ratio, a: cpu_v2vam_elcrn__lossy, cell: lossy__0.3, b_cell: ideal, at_least: 0.70, splits: [test]}
  - {text: "the default's ideal-channel gain >= 70 % of Scheme I V2VAM's, AP@0.5 (issue 11)", kind: gain_ratio, a: cpu_v2vam_elcrn__lossy, cell: ideal, b: cpu_v2vam__ideal, b_cell: ideal, at_least: 0.70}
  - {text: "the default's ideal-channel gain >= 70 % of Scheme I V2VAM's, AP@0.7 (issue 11)", kind: gain_ratio, a: cpu_v2vam_elcrn__lossy, cell: ideal, b: cpu_v2vam__ideal, b_cell: ideal, at_least: 0.70, metric: ap_70}
  # the same ratio by the issue's own formula, the paper's: gains over No Fusion, not over each
  # model's own ego-only output ((0.783 - 0.602) / (0.861 - 0.602), 0.602 = No Fusion's AP@0.7)
  - {text: "the default's ideal-channel gain over No Fusion >= 70 % of Scheme I V2VAM's, AP@0.5 (issue 11, the paper's formula)", kind: gain_ratio, a: cpu_v2vam_elcrn__lossy, cell: ideal, b: cpu_v2vam__ideal, b_cell: ideal, base: cpu_none__ideal, at_least: 0.70}
  - {text: "the default's ideal-channel gain over No Fusion >= 70 % of Scheme I V2VAM's, AP@0.7 (issue 11, the paper's formula)", kind: gain_ratio, a: cpu_v2vam_elcrn__lossy, cell: ideal, b: cpu_v2vam__ideal, b_cell: ideal, base: cpu_none__ideal, at_least: 0.70, metric: ap_70}
  # the same ratios for the candidate with Scheme I's fusion and head kept
  - {text: "kept fusion and head: ideal-channel gain >= 70 % of Scheme I V2VAM's, AP@0.5 (issue 11)", kind: gain_ratio, a: cpu_v2vam_elcrn_keep__lossy, cell: ideal, b: cpu_v2vam__ideal, b_cell: ideal, at_least: 0.70}
  - {text: "kept fusion and head: ideal-channel gain >= 70 % of Scheme I V2VAM's, AP@0.7 (issue 11)", kind: gain_ratio, a: cpu_v2vam_elcrn_keep__lossy, cell: ideal, b: cpu_v2vam__ideal, b_cell: ideal, at_least: 0.70, metric: ap_70}
  - {text: "kept fusion and head: at every fixed p never below its own ego-only output, AP@0.5 (lower bound >= -0.01; issue 11)", kind: gain_floor, a: cpu_v2vam_elcrn_keep__lossy, cells: [lossy__0.0, lossy__0.1, lossy__0.2, lossy__0.3, lossy__0.4, lossy__0.5, lossy__0.6, lossy__0.7, lossy__0.8, lossy__0.9, lossy__1.0], at_least: -0.01, splits: [test]}
  - {text: "kept fusion and head: at every fixed p never below its own ego-only output, AP@0.7 (issue 11)", kind: gain_floor, a: cpu_v2vam_elcrn_keep__lossy, cells: [lossy__0.0, lossy__0.1, lossy__0.2, lossy__0.3, lossy__0.4, lossy__0.5, lossy__0.6, lossy__0.7, lossy__0.8, lossy__0.9, lossy__1.0], at_least: -0.01, splits: [test], metric: ap_70}
  - {text: "kept fusion and head: at p = 0.3 keeps >= 70 % of its ideal-channel gain, AP@0.5 (issue 11)", kind: gain_ratio, a: cpu_v2vam_elcrn_keep__lossy, cell: lossy__0.3, b_cell: ideal, at_least: 0.70, splits: [test]}
  - {text: "kept fusion and head: repair at p = 0.3, correlation >= 0.8 (issue 11)", kind: repair, a: cpu_v2vam_elcrn_keep__lossy, stat: corr_repaired, p: 0.3, at_least: 0.8}
  - {text: "kept fusion and head: repair at p = 0.7, correlation >= 0.5 (issue 11)", kind: repair, a: cpu_v2vam_elcrn_keep__lossy, stat: corr_repaired, p: 0.7, at_least: 0.5}
  - {text: "kept fusion and head: gain under Lossy >= 0.10 AP@0.5 (issue 11)", kind: gain, a: cpu_v2vam_elcrn_keep__lossy, cell: lossy__U, at_least: 0.10}
  - {text: "kept fusion and head: gain under Lossy >= 0.05 AP@0.7 (issue 11)", kind: gain, a: cpu_v2vam_elcrn_keep__lossy, cell: lossy__U, at_least: 0.05, metric: ap_70}
  # the same targets for the default's weights with clean-channel statistics for intact frames
  - {text: "clean statistics: gain under Lossy >= 0.10 AP@0.5 (issue 11)", kind: gain, a: cpu_v2vam_elcrn_cleannorm__lossy, cell: lossy__U, at_least: 0.10}
  - {text: "clean statistics: gain under Lossy >= 0.05 AP@0.7 (issue 11)", kind: gain, a: cpu_v2vam_elcrn_cleannorm__lossy, cell: lossy__U, at_least: 0.05, metric: ap_70}
  - {text: "clean statistics: at every fixed p never below its own ego-only output, AP@0.5 (lower bound >= -0.01; issue 11)", kind: gain_floor, a: cpu_v2vam_elcrn_cleannorm__lossy, cells: [lossy__0.0, lossy__0.1, lossy__0.2, lossy__0.3, lossy__0.4, lossy__0.5, lossy__0.6, lossy__0.7, lossy__0.8, lossy__0.9, lossy__1.0], at_least: -0.01, splits: [test]}
  - {text: "clean statistics: at every fixed p never below its own ego-only output, AP@0.7 (issue 11)", kind: gain_floor, a: cpu_v2vam_elcrn_cleannorm__lossy, cells: [lossy__0.0, lossy__0.1, lossy__0.2, lossy__0.3, lossy__0.4, lossy__0.5, lossy__0.6, lossy__0.7, lossy__0.8, lossy__0.9, lossy__1.0], at_least: -0.01, splits: [test], metric: ap_70}
  - {text: "clean statistics: at p = 0.3 keeps >= 70 % of its ideal-channel gain, AP@0.5 (issue 11)", kind: gain_ratio, a: cpu_v2vam_elcrn_cleannorm__lossy, cell: lossy__0.3, b_cell: ideal, at_least: 0.70, splits: [test]}
  - {text: "clean statistics: ideal-channel gain >= 70 % of Scheme I V2VAM's, AP@0.5 (issue 11)", kind: gain_ratio, a: cpu_v2vam_elcrn_cleannorm__lossy, cell: ideal, b: cpu_v2vam__ideal, b_cell: ideal, at_least: 0.70}
  - {text: "clean statistics: ideal-channel gain >= 70 % of Scheme I V2VAM's, AP@0.7 (issue 11)", kind: gain_ratio, a: cpu_v2vam_elcrn_cleannorm__lossy, cell: ideal, b: cpu_v2vam__ideal, b_cell: ideal, at_least: 0.70, metric: ap_70}
  - {text: "clean statistics: ideal-channel gain over No Fusion >= 70 % of Scheme I V2VAM's, AP@0.7 (issue 11, the paper's formula)", kind: gain_ratio, a: cpu_v2vam_elcrn_cleannorm__lossy, cell: ideal, b: cpu_v2vam__ideal, b_cell: ideal, base: cpu_none__ideal, at_least: 0.70, metric: ap_70}
  - {text: "clean statistics: at 20 % Bernoulli fragment loss keeps >= 90 % of its ideal-channel gain (issue 13)", kind: gain_ratio, a: cpu_v2vam_elcrn_cleannorm__lossy, cell: packet_bernoulli__0.2, b_cell: ideal, at_least: 0.90}
  - {text: "clean statistics: up to 60 % fragment loss never below its own ego-only output (issue 13)", kind: gain_floor, a: cpu_v2vam_elcrn_cleannorm__lossy, cells: [packet_bernoulli__0.1, packet_bernoulli__0.2, packet_bernoulli__0.4, packet_bernoulli__0.6, packet_bursty__0.1, packet_bursty__0.2, packet_bursty__0.4, packet_bursty__0.6], at_least: -0.01}
  # the same targets for the per-frame default (configs/cpu_v2vam_elcrn_frame_cleannorm.yaml)
  - {text: "per-frame default: gain under Lossy >= 0.10 AP@0.5 (issue 11)", kind: gain, a: cpu_v2vam_elcrn_frame_cleannorm__lossy, cell: lossy__U, at_least: 0.10}
  - {text: "per-frame default: gain under Lossy >= 0.05 AP@0.7 (issue 11)", kind: gain, a: cpu_v2vam_elcrn_frame_cleannorm__lossy, cell: lossy__U, at_least: 0.05, metric: ap_70}
  - {text: "per-frame default: at every fixed p never below its own ego-only output, AP@0.5 (lower bound >= -0.01; issue 11)", kind: gain_floor, a: cpu_v2vam_elcrn_frame_cleannorm__lossy, cells: [lossy__0.0, lossy__0.1, lossy__0.2, lossy__0.3, lossy__0.4, lossy__0.5, lossy__0.6, lossy__0.7, lossy__0.8, lossy__0.9, lossy__1.0], at_least: -0.01, splits: [test]}
  - {text: "per-frame default: at every fixed p never below its own ego-only output, AP@0.7 (issue 11)", kind: gain_floor, a: cpu_v2vam_elcrn_frame_cleannorm__lossy, cells: [lossy__0.0, lossy__0.1, lossy__0.2, lossy__0.3, lossy__0.4, lossy__0.5, lossy__0.6, lossy__0.7, lossy__0.8, lossy__0.9, lossy__1.0], at_least: -0.01, splits: [test], metric: ap_70}
  - {text: "per-frame default: at p = 0.3 keeps >= 70 % of its ideal-channel gain, AP@0.5 (issue 11)", kind: gain_ratio, a: cpu_v2vam_elcrn_frame_cleannorm__lossy, cell: lossy__0.3, b_cell: ideal, at_least: 0.70, splits: [test]}
  - {text: "per-frame default: ideal-channel gain >= 70 % of Scheme I V2VAM's, AP@0.5 (issue 11)", kind: gain_ratio, a: cpu_v2vam_elcrn_frame_cleannorm__lossy, cell: ideal, b: cpu_v2vam__ideal, b_cell: ideal, at_least: 0.70}
  - {text: "per-frame default: ideal-channel gain >= 70 % of Scheme I V2VAM's, AP@0.7 (issue 11)", kind: gain_ratio, a: cpu_v2vam_elcrn_frame_cleannorm__lossy, cell: ideal, b: cpu_v2vam__ideal, b_cell: ideal, at_least: 0.70, metric: ap_70}
  - {text: "per-frame default: ideal-channel gain over No Fusion >= 70 % of Scheme I V2VAM's, AP@0.5 (issue 11, the paper's formula)", kind: gain_ratio, a: cpu_v2vam_elcrn_frame_cleannorm__lossy, cell: ideal, b: cpu_v2vam__ideal, b_cell: ideal, base: cpu_none__ideal, at_least: 0.70}
  - {text: "per-frame default: ideal-channel gain over No Fusion >= 70 % of Scheme I V2VAM's, AP@0.7 (issue 11, the paper's formula)", kind: gain_ratio, a: cpu_v2vam_elcrn_frame_cleannorm__lossy, cell: ideal, b: cpu_v2vam__ideal, b_cell: ideal, base: cpu_none__ideal, at_least: 0.70, metric: ap_70}
  - {text: "per-frame default: repair at p = 0.3, correlation >= 0.8 (issue 11)", kind: repair, a: cpu_v2vam_elcrn_frame_cleannorm__lossy, stat: corr_repaired, p: 0.3, at_least: 0.8}
  - {text: "per-frame default: repair at p = 0.3, relative L1 <= 0.5 of the zero predictor's (issue 11)", kind: repair, a: cpu_v2vam_elcrn_frame_cleannorm__lossy, stat: repaired_over_zero, p: 0.3, at_most: 0.5}
  - {text: "per-frame default: repair at p = 0.7, correlation >= 0.5 (issue 11)", kind: repair, a: cpu_v2vam_elcrn_frame_cleannorm__lossy, stat: corr_repaired, p: 0.7, at_least: 0.5}
  - {text: "per-frame default: at 20 % Bernoulli fragment loss keeps >= 90 % of its ideal-channel gain (issue 13)", kind: gain_ratio, a: cpu_v2vam_elcrn_frame_cleannorm__lossy, cell: packet_bernoulli__0.2, b_cell: ideal, at_least: 0.90}
  - {text: "per-frame default: up to 60 % fragment loss never below its own ego-only output (issue 13)", kind: gain_floor, a: cpu_v2vam_elcrn_frame_cleannorm__lossy, cells: [packet_bernoulli__0.1, packet_bernoulli__0.2, packet_bernoulli__0.4, packet_bernoulli__0.6, packet_bursty__0.1, packet_bursty__0.2, packet_bursty__0.4, packet_bursty__0.6], at_least: -0.01}
  # the same targets for the erasure-aware default (configs/cpu_v2vam_elcrn_frame_known_mixed.yaml)
  - {text: "erasure-aware per-frame: gain under Lossy >= 0.10 AP@0.5 (issue 11)", kind: gain, a: cpu_v2vam_elcrn_frame_known_mixed__lossy, cell: lossy__U, at_least: 0.10}
  - {text: "erasure-aware per-frame: gain under Lossy >= 0.05 AP@0.7 (issue 11)", kind: gain, a: cpu_v2vam_elcrn_frame_known_mixed__lossy, cell: lossy__U, at_least: 0.05, metric: ap_70}
  - {text: "erasure-aware per-frame: at every fixed p never below its own ego-only output, AP@0.5 (lower bound >= -0.01; issue 11)", kind: gain_floor, a: cpu_v2vam_elcrn_frame_known_mixed__lossy, cells: [lossy__0.0, lossy__0.1, lossy__0.2, lossy__0.3, lossy__0.4, lossy__0.5, lossy__0.6, lossy__0.7, lossy__0.8, lossy__0.9, lossy__1.0], at_least: -0.01, splits: [test]}
  - {text: "erasure-aware per-frame: at every fixed p never below its own ego-only output, AP@0.7 (issue 11)", kind: gain_floor, a: cpu_v2vam_elcrn_frame_known_mixed__lossy, cells: [lossy__0.0, lossy__0.1, lossy__0.2, lossy__0.3, lossy__0.4, lossy__0.5, lossy__0.6, lossy__0.7, lossy__0.8, lossy__0.9, lossy__1.0], at_least: -0.01, splits: [test], metric: ap_70}
  - {text: "erasure-aware per-frame: at p = 0.3 keeps >= 70 % of its ideal-channel gain, AP@0.5 (issue 11)", kind: gain_ratio, a: cpu_v2vam_elcrn_frame_known_mixed__lossy, cell: lossy__0.3, b_cell: ideal, at_least: 0.70, splits: [test]}
  - {text: "erasure-aware per-frame: ideal-channel gain >= 70 % of Scheme I V2VAM's, AP@0.5 (issue 11)", kind: gain_ratio, a: cpu_v2vam_elcrn_frame_known_mixed__lossy, cell: ideal, b: cpu_v2vam__ideal, b_cell: ideal, at_least: 0.70}
  - {text: "erasure-aware per-frame: ideal-channel gain >= 70 % of Scheme I V2VAM's, AP@0.7 (issue 11)", kind: gain_ratio, a: cpu_v2vam_elcrn_frame_known_mixed__lossy, cell: ideal, b: cpu_v2vam__ideal, b_cell: ideal, at_least: 0.70, metric: ap_70}
  - {text: "erasure-aware per-frame: ideal-channel gain over No Fusion >= 70 % of Scheme I V2VAM's, AP@0.5 (issue 11, the paper's formula)", kind: gain_ratio, a: cpu_v2vam_elcrn_frame_known_mixed__lossy, cell: ideal, b: cpu_v2vam__ideal, b_cell: ideal, base: cpu_none__ideal, at_least: 0.70}
  - {text: "erasure-aware per-frame: ideal-channel gain over No Fusion >= 70 % of Scheme I V2VAM's, AP@0.7 (issue 11, the paper's formula)", kind: gain_ratio, a: cpu_v2vam_elcrn_frame_known_mixed__lossy, cell: ideal, b: cpu_v2vam__ideal, b_cell: ideal, base: cpu_none__ideal, at_least: 0.70, metric: ap_70}
  - {text: "erasure-aware per-frame: repair at p = 0.3, correlation >= 0.8 (issue 11)", kind: repair, a: cpu_v2vam_elcrn_frame_known_mixed__lossy, stat: corr_repaired, p: 0.3, at_least: 0.8}
  - {text: "erasure-aware per-frame: repair at p = 0.3, relative L1 <= 0.5 of the zero predictor's (issue 11)", kind: repair, a: cpu_v2vam_elcrn_frame_known_mixed__lossy, stat: repaired_over_zero, p: 0.3, at_most: 0.5}
  - {text: "erasure-aware per-frame: repair at p = 0.7, correlation >= 0.5 (issue 11)", kind: repair, a: cpu_v2vam_elcrn_frame_known_mixed__lossy, stat: corr_repaired, p: 0.7, at_least: 0.5}
  - {text: "erasure-aware per-frame: at 20 % Bernoulli fragment loss keeps >= 90 % of its ideal-channel gain (issue 13)", kind: gain_ratio, a: cpu_v2vam_elcrn_frame_known_mixed__lossy, cell: packet_bernoulli__0.2, b_cell: ideal, at_least: 0.90}
  - {text: "erasure-aware per-frame: up to 60 % fragment loss never below its own ego-only output (issue 13)", kind: gain_floor, a: cpu_v2vam_elcrn_frame_known_mixed__lossy, cells: [packet_bernoulli__0.1, packet_bernoulli__0.2, packet_bernoulli__0.4, packet_bernoulli__0.6, packet_bursty__0.1, packet_bursty__0.2, packet_bursty__0.4, packet_bursty__0.6], at_least: -0.01}
  - {text: "repair at p = 0.3: correlation with the clean feature >= 0.8 (issue 11)", kind: repair, a: cpu_v2vam_elcrn__lossy, stat: corr_repaired, p: 0.3, at_least: 0.8}
  - {text: "repair at p = 0.3: relative L1 <= 0.5 of the zero predictor's (issue 11)", kind: repair, a: cpu_v2vam_elcrn__lossy, stat: repaired_over_zero, p: 0.3, at_most: 0.5}
  - {text: "repair at p = 0.7: correlation with the clean feature >= 0.5 (issue 11)", kind: repair, a: cpu_v2vam_elcrn__lossy, stat: corr_repaired, p: 0.7, at_least: 0.5}
  # issue 13: packet loss
  - {text: "at 20 % Bernoulli fragment loss the default keeps >= 90 % of its ideal-channel gain (issue 13)", kind: gain_ratio, a: cpu_v2vam_elcrn__lossy, cell: packet_bernoulli__0.2, b_cell: ideal, at_least: 0.90}
  - {text: "at 20 % Bernoulli fragment loss the erasure-aware variant keeps >= 90 % of its ideal-channel gain (issue 13)", kind: gain_ratio, a: cpu_v2vam_elcrn_known__lossy, cell: packet_bernoulli__0.2, b_cell: ideal, at_least: 0.90}
  - {text: "up to 60 % fragment loss (Bernoulli, bursty) the default is never below its own ego-only output (issue 13)", kind: gain_floor, a: cpu_v2vam_elcrn__lossy, cells: [packet_bernoulli__0.1, packet_bernoulli__0.2, packet_bernoulli__0.4, packet_bernoulli__0.6, packet_bursty__0.1, packet_bursty__0.2, packet_bursty__0.4, packet_bursty__0.6], at_least: -0.01}
  - {text: "up to 60 % fragment loss the erasure-aware variant is never below its own ego-only output (issue 13)", kind: gain_floor, a: cpu_v2vam_elcrn_known__lossy, cells: [packet_bernoulli__0.1, packet_bernoulli__0.2, packet_bernoulli__0.4, packet_bernoulli__0.6, packet_bursty__0.1, packet_bursty__0.2, packet_bursty__0.4, packet_bursty__0.6], at_least: -0.01}
