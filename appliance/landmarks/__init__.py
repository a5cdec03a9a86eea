"""Landmark detection shared by training and inference: preprocessing, model files, metrics.

numpy/OpenCV/onnxruntime only; the training stack (torch) lives in appliance.training.
"""
