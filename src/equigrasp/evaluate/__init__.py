"""Evaluation: EMD metric, the paper's experiments, reports, pictures and the CLI.

``equigrasp evaluate --model DIR --experiment average|consistency|partial|timing``;
``equigrasp evaluate --compare LABEL=MODEL ...``: several models side by side
(:mod:`equigrasp.evaluate.compare`).
"""
