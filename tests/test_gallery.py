"""docs/gallery.md lists every figure in results/ and is what `python docs/gallery.py` writes."""

import importlib.util
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_the_gallery_is_current_and_covers_every_figure():
    spec = importlib.util.spec_from_file_location("gallery", ROOT / "docs" / "gallery.py")
    gallery = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gallery)
    assert gallery.check() == []
    assert (ROOT / "docs" / "gallery.md").read_text() == gallery.render(), "rerun `make gallery`"
