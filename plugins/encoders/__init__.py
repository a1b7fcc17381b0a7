"""fw built-in encoders."""
