"""Deployment: the ONNX graphs of a trained tracker and the export that writes them.

``onnx_export``  export-only graphs and :func:`export_onnx` (run by :class:`torchsil.runtime.OnnxTracker`)
"""
