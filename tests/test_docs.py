"""The project's own pages stay true: docs/architecture.md names every module it maps."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
ARCHITECTURE = ROOT / "docs" / "architecture.md"


def _mapped_names(folder: Path) -> list[str]:
    """How the page names each module of ``folder``: ``name.py`` at the top, ``sub/name.py`` in a subpackage."""
    return [p.relative_to(folder).as_posix() for p in sorted(folder.glob("*.py")) + sorted(folder.glob("*/*.py"))
            if (folder / p.relative_to(folder).parts[0]).is_file() or (p.parent / "__init__.py").is_file()]


@pytest.mark.parametrize("package", ["hmbench", "estimators"])
def test_architecture_page_names_every_module(package):
    text = ARCHITECTURE.read_text(encoding="utf-8")
    names = [n for n in _mapped_names(ROOT / package) if package == "hmbench" or n != "__init__.py"]
    if package == "estimators":  # estimators/cnn/ is one row, its modules named in it without the folder
        names = [n.removeprefix("cnn/") for n in names if n != "cnn/__init__.py"]
    missing = [n for n in names if f"`{n}`" not in text]
    assert not missing, f"docs/architecture.md does not name {package}/{', '.join(missing)}: add a row for each"


def test_architecture_page_names_every_dataset_package():
    text = ARCHITECTURE.read_text(encoding="utf-8")
    packages = [p.name for p in sorted((ROOT / "datasets").iterdir()) if (p / "__init__.py").is_file()]
    assert packages and all(f"`{name}/`" in text for name in packages), packages
