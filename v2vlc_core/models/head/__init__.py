"""Head stage: anchors and box coding, the anchor head's training targets and losses, decoding + NMS."""
