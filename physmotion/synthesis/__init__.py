"""Motion synthesis with DLow (paper section 3.4, 4.3; docs/synthesis.md).

``windows``: fixed-length history/future windows and the per-source training datasets;
``metrics``: the DLow protocol's diversity and accuracy metrics; ``tables``: the Table 5
analogue; ``plots``: sampled futures against the ground truth; ``models``: the cVAE, the
DLow sampler and their losses; ``train``: checkpointed, resumable training, sampling, saving;
``onnx_export``: the models as one ONNX graph; ``runtime``: sampling that graph with
onnxruntime (no torch), as ``scripts/synthesize.py`` does.
"""
