"""fw core: contracts and orchestration. Concrete components live in `fw.plugins`."""
