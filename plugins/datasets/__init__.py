"""fw built-in datasets."""
