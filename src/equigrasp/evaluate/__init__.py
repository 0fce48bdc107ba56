"""Evaluation: EMD metric, the paper's experiments, reports, pictures and the CLI.

``equigrasp evaluate --model DIR --experiment average|consistency|partial|timing``.
"""
