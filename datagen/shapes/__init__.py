"""Procedural category generators: ``GENERATORS[category](rng) -> Shape`` (built in metres, y up)."""

from datagen.shapes import bottle, bowl, camera, can, laptop, mug, teapot

GENERATORS = {
    "bottle": bottle.generate,
    "bowl": bowl.generate,
    "camera": camera.generate,
    "can": can.generate,
    "laptop": laptop.generate,
    "mug": mug.generate,
    "teapot": teapot.generate,
}
