"""What a browser tab does over time, apart from drawing: planning runs, the play chain, recordings, detections.

Each controller belongs to one Session and works in its own thread or pool; the Session wires
panels to them and draws what they leave in its state.
"""
