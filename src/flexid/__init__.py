"""flexid: neural identification of flexible-wing aircraft from flight-test data."""

from flexid.data.sortie import Sortie
from flexid.data.sortie_file import read_sortie, write_sortie

__all__ = ["Sortie", "read_sortie", "write_sortie"]
