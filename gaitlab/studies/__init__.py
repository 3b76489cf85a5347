"""The paper's studies over the library (sec. 6.3, 8): the simulated optimization loop (simulated), the
ensembles of seeded runs (experiments), model-free baselines (baselines) and the model-accuracy experiment
(accuracy)."""
