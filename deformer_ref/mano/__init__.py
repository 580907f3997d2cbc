"""MANO hand model."""
