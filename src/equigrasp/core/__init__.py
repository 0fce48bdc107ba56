"""The model core: Lie groups, Vector-Neuron layers, flows and the EquiGraspFlow model.

Nothing here imports from the harness (data, simulator, evaluation, training, CLI).
"""
