"""The multi-task intention and trajectory predictor, and its online adaptation.

Dimension letters, the same everywhere: B batch, T observed steps, H predicted horizon,
F features per step, D hidden size, K number of intentions.
"""
