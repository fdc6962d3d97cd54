"""Running a trained model outside training: preparing it for inference (BatchNorm folded,
channels-last, bf16; :mod:`~c2f.deploy.inference`), the ONNX export and its check
(:mod:`~c2f.deploy.export`), and the compiled runtimes, ONNX Runtime and OpenVINO in fp32, bf16
and int8 (:mod:`~c2f.deploy.runtime`). ``onnx``, ``onnxruntime``, ``openvino`` and ``nncf`` (the
``deploy`` extra) are imported only where used; training never imports this package.

The names below are plain data, importable without torch, so that the command line can offer
them as choices and still print ``--help`` fast.
"""

# the runtimes a model is compiled for (c2f.deploy.runtime.compile_model); "eager", the model as
# trained, is not compiled and is :class:`c2f.predictor.Predictor`'s default
RUNTIMES = ("torch", "onnxruntime", "openvino")
PRECISIONS = ("fp32", "bf16", "int8")
