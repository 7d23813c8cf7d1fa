"""viser's web client as the server serves it at /viewer/, and the hashes its page policy allows.

viser (1.1) ships its client as one `index.html`: an inline loader script carries the app as a
zstd-compressed, base-88-encoded `data-p` attribute (`data-ss` bytes of CSS, then `data-cs` bytes
of JavaScript), unpacks it with a WebAssembly zstd decoder and inserts it as an inline `<style>`
and an inline module `<script>`. A Content-Security-Policy without `'unsafe-inline'` allows those
by their SHA-256 only, so the same unpacking is done here once, to hash exactly the script the
loader will insert; any other inline script (an injected one) stays blocked.
"""

from __future__ import annotations

import dataclasses
import functools
import html
import pathlib
import re

import viser
import zstandard

from server.page_policy import inline_hashes, sha256_source

VISER_CLIENT = pathlib.Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"
# The console caps the view's frame rate through this, loaded before viser's scripts (see the file).
GOVERNOR_TAG = '<script src="/static/view_governor.js"></script>'
# viser shows its notices (e.g. "Software WebGL rendering detected" on a machine without a GPU) at
# its top-left, which is under the console's telemetry panel: move them into the free strip right
# of it (x >= 324 px, where server.viewer.view floats viser's own panel), below that panel. (An
# inline style: the page's policy allows inline styles, see server.routes.viewer_proxy.)
NOTICES_TAG = ('<style>.mantine-Notifications-root[data-position="top-left"]'
               " { left: 324px !important; top: 64px !important; }</style>")
_ALPHABET = "!#$%()*+,-./0123456789:;=?@ABCDEFGHIJKLMNOPQRSTUVWXYZ[\\]^_abcdefghijklmnopqrstuvwxyz{|}~"
_VALUE = {c: i for i, c in enumerate(_ALPHABET)}
_PACKED = re.compile(r'<script data-p="([^"]*)" data-ss="(\d+)" data-cs="(\d+)">')


@dataclasses.dataclass(frozen=True)
class ClientPage:
    html: str
    script_hashes: list[str]  # CSP sources: the loader and the app it inserts


def decode_base88(text: str) -> bytes:
    """The loader's `de()`: 5 characters → 4 bytes (big-endian), a short tail → one byte fewer."""
    out = bytearray()
    full = len(text) - len(text) % 5
    for i in range(0, full, 5):
        value = 0
        for c in text[i:i + 5]:
            value = value * 88 + _VALUE[c]
        out += value.to_bytes(4, "big")
    tail = text[full:]
    if tail:
        value = 0
        for c in tail:
            value = value * 88 + _VALUE[c]
        out += value.to_bytes(len(tail) - 1, "big")
    return bytes(out)


def unpack_client(page: str) -> tuple[bytes, bytes]:
    """(CSS, JavaScript) the loader of viser's `page` inserts; ValueError when the page is not packed
    the way this module knows (a viser release that changed its loader)."""
    match = _PACKED.search(page)
    if match is None:
        raise ValueError(f"{VISER_CLIENT}: no packed client (data-p/data-ss/data-cs) found: viser's loader changed")
    packed, css_bytes, js_bytes = html.unescape(match.group(1)), int(match.group(2)), int(match.group(3))
    unpacked = zstandard.ZstdDecompressor().decompress(decode_base88(packed), max_output_size=css_bytes + js_bytes)
    if len(unpacked) != css_bytes + js_bytes:
        raise ValueError(f"{VISER_CLIENT}: unpacked {len(unpacked)} bytes, the page says {css_bytes + js_bytes}")
    return unpacked[:css_bytes], unpacked[css_bytes:]


@functools.cache
def client_page() -> ClientPage:
    page = VISER_CLIENT.read_text().replace("<head>", "<head>" + GOVERNOR_TAG + NOTICES_TAG, 1)
    scripts, _ = inline_hashes(page)
    _, js = unpack_client(page)
    return ClientPage(page, scripts + [sha256_source(js)])
