"""fw built-in fusion."""
