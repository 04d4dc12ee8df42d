"""The project's own pages stay true: docs/architecture.md names every module it maps."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
ARCHITECTURE = ROOT / "docs" / "architecture.md"


@pytest.mark.parametrize("package", ["hmbench", "estimators"])
def test_architecture_page_names_every_module(package):
    text = ARCHITECTURE.read_text(encoding="utf-8")
    missing = [p.name for p in sorted((ROOT / package).glob("*.py"))
               if p.name != "__init__.py" or package == "hmbench"
               if f"`{p.name}`" not in text]
    assert not missing, f"docs/architecture.md does not name {package}/{', '.join(missing)}: add a row for each"


def test_architecture_page_names_every_dataset_package():
    text = ARCHITECTURE.read_text(encoding="utf-8")
    packages = [p.name for p in sorted((ROOT / "datasets").iterdir()) if (p / "__init__.py").is_file()]
    assert packages and all(f"`{name}/`" in text for name in packages), packages
