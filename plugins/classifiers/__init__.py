"""fw built-in classifiers."""
