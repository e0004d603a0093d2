"""A plug-in module that fails on import (tests/test_extensions.py): it must break only a scenario that selects it."""

raise RuntimeError("this plug-in is broken on purpose\nand its message has a second line")
