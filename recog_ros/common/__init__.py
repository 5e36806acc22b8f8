"""The lowest layer: error types, and the frames, step and neighbourhood every layer shares."""
