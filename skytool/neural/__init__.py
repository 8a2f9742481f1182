"""The neural sky model: an MLP from sun and view directions (and turbidity, albedo) to RGB radiance.

``fit`` trains it with torch, ``export`` writes ONNX, ``runtime`` evaluates it with onnxruntime, and
``model`` holds the self-describing ``model.npz`` and a numpy forward pass.
"""
