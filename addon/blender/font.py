"""A hand-made proportional bitmap font (5x7 capitals, lowercase with descenders) for the PNG charts.

Each glyph is its pixel rows, top to bottom, separated by spaces; rows 0-6 sit on the baseline,
rows 7-8 are the descender. Width is the row length, so narrow glyphs take less room.
"""
import torch

ROWS = 9      # cap height 7 + descender 2
CAP = 7
GAP = 1       # pixels between glyphs (before scaling)

GLYPHS = {
    "A": ".###. #...# #...# ##### #...# #...# #...#",
    "B": "####. #...# #...# ####. #...# #...# ####.",
    "C": ".###. #...# #.... #.... #.... #...# .###.",
    "D": "####. #...# #...# #...# #...# #...# ####.",
    "E": "##### #.... #.... ####. #.... #.... #####",
    "F": "##### #.... #.... ####. #.... #.... #....",
    "G": ".###. #...# #.... #.### #...# #...# .####",
    "H": "#...# #...# #...# ##### #...# #...# #...#",
    "I": "### .#. .#. .#. .#. .#. ###",
    "J": "..### ...#. ...#. ...#. ...#. #..#. .##..",
    "K": "#...# #..#. #.#.. ##... #.#.. #..#. #...#",
    "L": "#.... #.... #.... #.... #.... #.... #####",
    "M": "#...# ##.## #.#.# #.#.# #...# #...# #...#",
    "N": "#...# #...# ##..# #.#.# #..## #...# #...#",
    "O": ".###. #...# #...# #...# #...# #...# .###.",
    "P": "####. #...# #...# ####. #.... #.... #....",
    "Q": ".###. #...# #...# #...# #.#.# #..#. .##.#",
    "R": "####. #...# #...# ####. #.#.. #..#. #...#",
    "S": ".#### #.... #.... .###. ....# ....# ####.",
    "T": "##### ..#.. ..#.. ..#.. ..#.. ..#.. ..#..",
    "U": "#...# #...# #...# #...# #...# #...# .###.",
    "V": "#...# #...# #...# #...# #...# .#.#. ..#..",
    "W": "#...# #...# #...# #.#.# #.#.# #.#.# .#.#.",
    "X": "#...# #...# .#.#. ..#.. .#.#. #...# #...#",
    "Y": "#...# #...# .#.#. ..#.. ..#.. ..#.. ..#..",
    "Z": "##### ....# ...#. ..#.. .#... #.... #####",
    "a": "..... ..... .###. ....# .#### #...# .####",
    "b": "#.... #.... #.##. ##..# #...# #...# ####.",
    "c": ".... .... .### #... #... #... .###",
    "d": "....# ....# .##.# #..## #...# #...# .####",
    "e": "..... ..... .###. #...# ##### #.... .###.",
    "f": "..## .#.. #### .#.. .#.. .#.. .#..",
    "g": "..... ..... .#### #...# #...# #...# .#### ....# .###.",
    "h": "#.... #.... #.##. ##..# #...# #...# #...#",
    "i": "# . # # # # #",
    "j": "..# ... .## ..# ..# ..# ..# #.# .#.",
    "k": "#... #... #..# #.#. ##.. #.#. #..#",
    "l": "#. #. #. #. #. #. .#",
    "m": "..... ..... ##.#. #.#.# #.#.# #.#.# #.#.#",
    "n": "..... ..... #.##. ##..# #...# #...# #...#",
    "o": "..... ..... .###. #...# #...# #...# .###.",
    "p": "..... ..... ####. #...# #...# #...# ####. #.... #....",
    "q": "..... ..... .#### #...# #...# #...# .#### ....# ....#",
    "r": ".... .... #.## ##.. #... #... #...",
    "s": "..... ..... .#### #.... .###. ....# ####.",
    "t": ".#.. .#.. #### .#.. .#.. .#.. ..##",
    "u": "..... ..... #...# #...# #...# #..## .##.#",
    "v": "..... ..... #...# #...# #...# .#.#. ..#..",
    "w": "..... ..... #...# #...# #.#.# #.#.# .#.#.",
    "x": "..... ..... #...# .#.#. ..#.. .#.#. #...#",
    "y": "..... ..... #...# #...# #...# #...# .#### ....# .###.",
    "z": "..... ..... ##### ...#. ..#.. .#... #####",
    "0": ".###. #...# #..## #.#.# ##..# #...# .###.",
    "1": "..#.. .##.. ..#.. ..#.. ..#.. ..#.. .###.",
    "2": ".###. #...# ....# ...#. ..#.. .#... #####",
    "3": "####. ....# ....# .###. ....# ....# ####.",
    "4": "...#. ..##. .#.#. #..#. ##### ...#. ...#.",
    "5": "##### #.... ####. ....# ....# #...# .###.",
    "6": "..##. .#... #.... ####. #...# #...# .###.",
    "7": "##### ....# ...#. ..#.. .#... .#... .#...",
    "8": ".###. #...# #...# .###. #...# #...# .###.",
    "9": ".###. #...# #...# .#### ....# ...#. .##..",
    " ": "... ... ... ... ... ... ...",
    ".": ". . . . . . #",
    ",": ".. .. .. .. .. .. .# #.",
    ":": ". . # . . . #",
    ";": ".. .. .# .. .. .. .# #.",
    "-": ".... .... .... #### .... .... ....",
    "+": "..... ..#.. ..#.. ##### ..#.. ..#.. .....",
    "/": "....# ....# ...#. ..#.. .#... #.... #....",
    "(": "..# .#. #.. #.. #.. .#. ..#",
    ")": "#.. .#. ..# ..# ..# .#. #..",
    "[": "## #. #. #. #. #. ##",
    "]": "## .# .# .# .# .# ##",
    "%": "##..# ##..# ...#. ..#.. .#... #..## #..##",
    "=": "..... ..... ##### ..... ##### ..... .....",
    "_": "..... ..... ..... ..... ..... ..... ..... #####",
    "<": "...# ..#. .#.. #... .#.. ..#. ...#",
    ">": "#... .#.. ..#. ...# ..#. .#.. #...",
    "|": "# # # # # # # # #",
    "°": ".#. #.# .#. ... ... ... ...",
    "*": "..... ..#.. #.#.# .###. #.#.# ..#.. .....",
    "#": ".#.#. .#.#. ##### .#.#. ##### .#.#. .#.#.",
    "'": "# # . . . . .",
    '"': "#.# #.# ... ... ... ... ...",
    "^": "..#.. .#.#. #...# ..... ..... ..... .....",
    "!": "# # # # # . #",
    "?": ".###. #...# ....# ...#. ..#.. ..... ..#..",
}
_cache = {}


def glyph(ch):
    """Bool mask [ROWS, w] of one character; unknown characters draw as '?'."""
    if ch not in _cache:
        rows = GLYPHS.get(ch, GLYPHS["?"]).split()
        rows += ["." * len(rows[0])] * (ROWS - len(rows))
        _cache[ch] = torch.tensor([[c == "#" for c in r] for r in rows])
    return _cache[ch]


def text_width(text, scale=2):
    """Width in pixels of text drawn at scale (no trailing gap)."""
    if not text:
        return 0
    return (sum(glyph(c).shape[1] + GAP for c in text) - GAP) * scale


def text_mask(text, scale=2):
    """Bool mask [ROWS * scale, text_width] of a whole string."""
    parts = []
    for i, c in enumerate(text):
        if i:
            parts.append(torch.zeros(ROWS, GAP, dtype=torch.bool))
        parts.append(glyph(c))
    mask = torch.cat(parts, 1) if parts else torch.zeros(ROWS, 0, dtype=torch.bool)
    return mask.repeat_interleave(scale, 0).repeat_interleave(scale, 1)


def blit(canvas, x, y, mask, color):
    """Paint mask's set pixels with color, its top-left corner at (x, y), clipped to the canvas."""
    x, y = int(round(x)), int(round(y))
    h, w = mask.shape
    x0, y0, x1, y1 = max(x, 0), max(y, 0), min(x + w, canvas.w), min(y + h, canvas.h)
    if x0 >= x1 or y0 >= y1:
        return
    m = mask[y0 - y:y1 - y, x0 - x:x1 - x]
    canvas.px[y0:y1, x0:x1, :3][m] = torch.tensor(color, dtype=canvas.px.dtype)


def _shift(length, anchor):
    return {"left": 0, "center": length / 2, "right": length}[anchor]


def draw_text(canvas, x, y, text, color=(0, 0, 0), scale=2, anchor="left"):
    """Draw text with its cap top at y; anchor says whether x is its left end, centre or right end."""
    mask = text_mask(text, scale)
    blit(canvas, x - _shift(mask.shape[1], anchor), y, mask, color)
    return mask.shape[1]


def draw_text_vertical(canvas, x, y, text, color=(0, 0, 0), scale=2, anchor="center"):
    """Text reading bottom to top (y-axis titles): x is its left edge, anchor places it along y."""
    mask = torch.rot90(text_mask(text, scale), 1)     # counter-clockwise: the first letter ends at the bottom
    blit(canvas, x, y - mask.shape[0] + _shift(mask.shape[0], anchor), mask, color)
    return mask.shape[0]
