"""The pure pipeline kernel (docs/architecture.md): one source, compiled by Cython where it can be."""
