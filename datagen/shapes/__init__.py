"""Procedural category generators, one module per category with ``generate(rng) -> Shape`` (built in metres,
y up); datagen.categories.BUILTIN names each one, and datagen.library imports it from there."""
