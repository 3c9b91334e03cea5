"""Pictures of a run: the front image with corridors and boxes, the bird's-eye panel, video frames, mp4."""
