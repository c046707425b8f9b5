"""Trained models out of flexid, for the tools that run them elsewhere (a hardware-in-the-loop
rig, a flight simulator, a real-time loop at the logger's rate).

Reads a trained module and its channel set (training, data, models); writes files.
- ``onnx.py``: a window model as one ONNX graph in physical units, with a JSON sidecar of its
  channels, units, window and sample rate (``flexid-export``).
"""
