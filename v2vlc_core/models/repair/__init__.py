"""Repair stage: the LC-aware repair networks (the paper's kernel LCRN, our element-aware one) and their losses."""
