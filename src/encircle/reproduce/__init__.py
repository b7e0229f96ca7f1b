"""The paper's tables and figures, regenerated beside its published numbers."""
