"""What a page's CSS makes of its text and focus, measured in the browser (WCAG 2.2's formulas).

`contrasts(page)`: every visible text's contrast with what lies behind it, from the computed
colours (opacity and translucent backgrounds blended in). `focus_ring(page)`: the focused
element's outline and its contrast with the ground around it.
"""

from __future__ import annotations

_COLOUR = """
  function parse(c) {
    const m = c && c.match(/rgba?\\(([^)]+)\\)/);
    if (!m) return null;
    const p = m[1].split(/[ ,\\/]+/).filter(Boolean).map(Number);
    return { r: p[0], g: p[1], b: p[2], a: p.length > 3 ? p[3] : 1 };
  }
  function blend(top, bottom) {
    const a = top.a;
    return { r: top.r * a + bottom.r * (1 - a), g: top.g * a + bottom.g * (1 - a), b: top.b * a + bottom.b * (1 - a), a: 1 };
  }
  function lum(c) {
    const f = (v) => { v /= 255; return v <= 0.03928 ? v / 12.92 : Math.pow((v + 0.055) / 1.055, 2.4); };
    return 0.2126 * f(c.r) + 0.7152 * f(c.g) + 0.0722 * f(c.b);
  }
  function ratio(a, b) {
    const x = lum(a), y = lum(b);
    return (Math.max(x, y) + 0.05) / (Math.min(x, y) + 0.05);
  }
  function ground(el) {
    const layers = [];
    for (let e = el; e; e = e.parentElement) {
      const c = parse(getComputedStyle(e).backgroundColor);
      if (c && c.a > 0) { layers.push(c); if (c.a >= 1) break; }
    }
    let bg = { r: 255, g: 255, b: 255, a: 1 };
    for (let i = layers.length - 1; i >= 0; i--) bg = blend(layers[i], bg);
    return bg;
  }
  function opacity(el) {
    let o = 1;
    for (let e = el; e; e = e.parentElement) o *= Number(getComputedStyle(e).opacity);
    return o;
  }
"""

CONTRASTS_JS = (
    "() => {"
    + _COLOUR
    + """
  const out = [];
  const seen = new Set();
  const walker = document.createTreeWalker(document.body, NodeFilter.SHOW_TEXT);
  while (walker.nextNode()) {
    const node = walker.currentNode;
    const el = node.parentElement;
    if (!node.textContent.trim() || seen.has(el)) continue;
    seen.add(el);
    const box = el.getBoundingClientRect();
    const style = getComputedStyle(el);
    if (box.width === 0 || box.height === 0 || style.visibility !== "visible") continue;
    if (el.closest("[disabled], [aria-disabled='true'], svg, noscript")) continue;  // WCAG exempts disabled controls
    const bg = ground(el);
    const fg0 = parse(style.color);
    const fg = blend({ ...fg0, a: fg0.a * opacity(el) }, bg);
    const size = parseFloat(style.fontSize), bold = Number(style.fontWeight) >= 700;
    out.push({ text: node.textContent.trim().slice(0, 60), ratio: Math.round(ratio(fg, bg) * 100) / 100,
               large: size >= 24 || (bold && size >= 18.66), element: el.tagName.toLowerCase() + "." + el.className });
  }
  return out;
}"""
)

FOCUS_JS = (
    "() => {"
    + _COLOUR
    + """
  const el = document.activeElement;
  if (!el || el === document.body) return null;
  const style = getComputedStyle(el);
  const colour = parse(style.outlineColor);
  const behind = ground(el.parentElement || el);
  return { element: el.tagName.toLowerCase() + (el.id ? "#" + el.id : "") + "." + el.className,
           width: parseFloat(style.outlineWidth), style: style.outlineStyle,
           ratio: colour ? Math.round(ratio(blend(colour, behind), behind) * 100) / 100 : 0 };
}"""
)


def contrasts(page) -> list[dict]:
    return page.evaluate(CONTRASTS_JS)


def low_contrast(page, minimum: float = 4.5) -> list[dict]:
    """Visible texts under ``minimum`` (4.5:1, WCAG AA for body text)."""
    return [c for c in contrasts(page) if c["ratio"] < minimum]


def focus_ring(page) -> dict | None:
    return page.evaluate(FOCUS_JS)


def tab_to(page, selector: str, limit: int = 60) -> dict:
    """Press Tab until ``selector`` has the focus (a keyboard user's way there); its ring."""
    for _ in range(limit):
        page.keyboard.press("Tab")
        if page.locator(f"{selector}:focus").count():
            ring = focus_ring(page)
            assert ring is not None
            return ring
    raise AssertionError(f"Tab never reached {selector}")
