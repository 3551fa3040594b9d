"""The paper's studies, on a trained driver: the fusion and layer tables (`.comparison`), the explainers
fitted on frozen features (`.features`), and the missing-feature study (`.absence`)."""
