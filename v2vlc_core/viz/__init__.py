"""Pictures: bird's-eye views of scenes and detections (matplotlib, Agg backend)."""
