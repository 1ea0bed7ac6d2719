"""The plant as standalone MJCF, and the adapter that drives a user's MuJoCo body.

``mjcf.export`` writes the package plant as a MuJoCo XML file (docs/model.md §11);
``mjcf.adapter.NeckAdapter`` couples the reflex controller to a user's own MuJoCo model.
Both build controllers and read presets, so they sit above ``presets`` in the layers
(docs/architecture.md); ``model`` never imports them.
"""
