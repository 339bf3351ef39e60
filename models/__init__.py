"""MJCF models of dockbench, shipped as package data.

``XML_DIR`` is the folder with ``vessel.xml``, ``harbour_*.xml`` and
``scene.xml``; see ``models/xml/README.md`` for where every number comes from.
"""

from pathlib import Path

XML_DIR = Path(__file__).resolve().parent / "xml"

__all__ = ["XML_DIR"]
