"""Object detectors (inference): the registry that builds one by name, ssd-vgg
with its second stage (``refine``), ONNX and HOG detectors, anchors and
calibration."""
