"""Deployment: the ONNX graphs of a trained tracker and the export that writes them.

``onnx_export``  export-only graphs and :func:`export_onnx` (run by :class:`torchsil.runtime.OnnxTracker`)
``step_graph``   ``tracker_step.onnx`` written node by node from the folded constants (few nodes: fast at batch 1)
"""
