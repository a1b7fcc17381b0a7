"""fw's built-in components, registered through the `fw` entry-point group like any plugin package."""
