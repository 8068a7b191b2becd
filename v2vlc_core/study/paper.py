"""The paper's published numbers (Li et al. 2023, Tables I-IV, OPV2V) and the display name of each
config in the study reports. The only numbers in the reports typed by hand."""

NAMES = {"cpu_none": "No Fusion", "cpu_fcooper": "F-Cooper", "cpu_v2vnet": "V2VNet", "cpu_attfuse": "AttFuse (OPV2V)",
         "cpu_v2vam": "V2VAM", "cpu_avefuse": "AveFuse", "cpu_v2vam_wo_intra": "V2VAM w/o Intra",
         "cpu_v2vam_wo_inter": "V2VAM w/o Inter", "cpu_avefuse_lcrn": "AveFuse+LCRN", "cpu_v2vam_lcrn": "V2VAM+LCRN",
         "cpu_cobevt": "CoBEVT", "cpu_v2xvit": "V2X-ViT", "cpu_v2vam_elcrn": "V2VAM+ELCRN (ours, trained statistics)",
         "cpu_v2vam_elcrn_ego": "ours, trained ego-only (capacity-matched)",
         "cpu_v2vam_elcrn_nounc": "ours w/o uncertainty",
         "cpu_v2vam_elcrn_keep": "ours, Scheme I fusion and head kept",
         "cpu_v2vam_lcrn_packet": "V2VAM+LCRN, packet fine-tune", "cpu_v2vam_elcrn_packet": "ours, packet fine-tune",
         "cpu_v2vam_elcrn_known": "ours, known erasures (packet fine-tune)",
         "cpu_v2vam_elcrn_known_mixed": "ours, known erasures (Lossy + packet fine-tune)",
         "cpu_v2vam_elcrn_cleannorm": "V2VAM+ELCRN, clean-channel statistics (ours, per-CAV curriculum)",
         "cpu_v2vam_elcrn_nounc_cleannorm": "ours w/o uncertainty, clean-channel statistics",
         "cpu_v2vam_elcrn_frame_cleannorm": "V2VAM+ELCRN, per-frame curriculum, clean-channel statistics (ours, Lossy only)",
         "cpu_v2vam_elcrn_frame_known_mixed": "V2VAM+ELCRN, per-frame, known erasures, Lossy + packet (ours, default)"}

# Published AP@0.5 / AP@0.7: (CARLA towns, Culver City) per (table, method, channel).
PAPER = {
    "I": {"cpu_none": {"ideal": (.679, .602, .557, .471), "lossy": (.679, .602, .557, .471)},
          "cpu_fcooper": {"ideal": (.844, .743, .874, .715), "lossy": (.036, .029, .196, .146)},
          "cpu_v2vnet": {"ideal": (.874, .712, .855, .630), "lossy": (.024, .014, .102, .061)},
          "cpu_attfuse": {"ideal": (.871, .793, .868, .745), "lossy": (.015, .011, .010, .006)},
          "cpu_cobevt": {"ideal": (.914, .836, .877, .748), "lossy": (.089, .069, .272, .202)},
          "cpu_v2xvit": {"ideal": (.840, .726, .877, .720), "lossy": (.083, .054, .107, .067)},
          "cpu_v2vam": {"ideal": (.926, .861, .885, .785), "lossy": (.085, .075, .095, .070)}},
    "II": {"cpu_none": {"ideal": (.679, .602, .557, .471), "lossy": (.679, .602, .557, .471)},
           "cpu_fcooper": {"ideal": (.677, .494, .758, .523), "lossy": (.677, .492, .656, .440)},
           "cpu_v2vnet": {"ideal": (.713, .465, .702, .408), "lossy": (.714, .465, .702, .409)},
           "cpu_attfuse": {"ideal": (.804, .645, .742, .576), "lossy": (.739, .603, .718, .561)},
           "cpu_cobevt": {"ideal": (.871, .740, .866, .688), "lossy": (.768, .582, .795, .586)},
           "cpu_v2xvit": {"ideal": (.793, .619, .731, .520), "lossy": (.770, .599, .717, .511)},
           "cpu_v2vam_lcrn": {"ideal": (.887, .783, .871, .709), "lossy": (.841, .705, .846, .663)}},
    "IV": {"cpu_none": (.679, .602, .557, .471), "cpu_avefuse": (.632, .325, .697, .374),
           "cpu_v2vam_wo_intra": (.613, .490, .637, .458), "cpu_v2vam_wo_inter": (.641, .494, .681, .504),
           "cpu_v2vam": (.709, .583, .761, .541), "cpu_avefuse_lcrn": (.698, .472, .714, .558),
           "cpu_v2vam_lcrn": (.841, .705, .846, .663)},
}
