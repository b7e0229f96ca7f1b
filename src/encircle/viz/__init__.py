"""Matplotlib plots and animations (Agg backend; files only, never a window)."""
