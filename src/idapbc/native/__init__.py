"""native layer."""
