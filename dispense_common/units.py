"""Mass units a prescription may be written in, converted to grams.

Traditional units nest in the 16-liang jin: 1 jin = 16 liang, 1 liang = 10 qian, 1 qian = 10 fen,
1 fen = 10 li. How many grams a jin is depends on where the prescriber writes: 500 g in the herb
paper (Table 2 footnote: 1 mace (錢) = 3.125 g), the default here; 604.79 g for the Hong Kong
catty and tael; 600 g in Taiwan. The pharmacy's policy (master_node/data/policy.yaml, jin_g)
says which, and every conversion takes it.
"""
import unicodedata

METRIC_G = {"g": 1.0, "mg": 0.001, "kg": 1000.0}
PER_JIN = {"jin": 1.0, "liang": 1 / 16, "qian": 1 / 160, "fen": 1 / 1600, "li": 1 / 16000}
JIN_G = 500.0  # herb paper Table 2 footnote: 1 mace = 3.125 g, i.e. the 16-liang jin of 500 g
QIAN_G = JIN_G * PER_JIN["qian"]  # 3.125 g, the herb paper's mace (its Yi Guan Jian in grams)

_ALIASES = {
    "g": ("g", "gm", "gram", "grams", "克"),
    "mg": ("mg", "milligram", "milligrams", "毫克"),
    "kg": ("kg", "kilogram", "kilograms", "公斤", "千克"),
    "jin": ("jin", "catty", "catties", "斤"),
    "liang": ("liang", "tael", "taels", "兩", "两"),
    "qian": ("qian", "mace", "maces", "錢", "钱"),
    "fen": ("fen", "candareen", "candareens", "分"),
    "li": ("li", "厘", "釐"),
}


def normalise_unit(unit: str) -> str:
    """Fold width, case and spacing so 'Mace', ' MACE ' and full-width 'ｍａｃｅ' match."""
    folded = unicodedata.normalize("NFKC", unit).casefold()
    return "".join(ch for ch in folded if not ch.isspace() and ch != ".")


_CANONICAL = {normalise_unit(alias): name for name, aliases in _ALIASES.items() for alias in aliases}


def accepted_units() -> list[str]:
    """Every spelling this module understands, for error messages and user interfaces."""
    return [alias for aliases in _ALIASES.values() for alias in aliases]


class UnknownUnit(ValueError):
    """The unit is not one of the accepted spellings."""

    def __init__(self, unit):
        self.unit = unit
        super().__init__(f"unknown unit {repr(unit)[:40]}; accepted units: {', '.join(accepted_units())}")


def canonical_unit(unit: str) -> str:
    """The canonical name ('g', 'qian', ...) of a unit spelling; raises UnknownUnit."""
    if not isinstance(unit, str):
        raise UnknownUnit(unit)
    name = _CANONICAL.get(normalise_unit(unit))
    if name is None:
        raise UnknownUnit(unit)
    return name


def grams_per_unit(unit: str, jin_g: float = JIN_G) -> float:
    """Grams in one `unit`; a traditional unit as a part of a jin of `jin_g` grams."""
    name = canonical_unit(unit)
    return METRIC_G[name] if name in METRIC_G else jin_g * PER_JIN[name]


def to_grams(amount: float, unit: str, jin_g: float = JIN_G) -> float:
    return float(amount) * grams_per_unit(unit, jin_g)
