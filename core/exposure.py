"""Whether a listening address may serve without API keys.

Without keys every caller is one owner with every job and forest, so an open service is only for
loopback (the embedded localhost default) unless the operator opts in with INTERPLAY_ALLOW_OPEN=1.
`interplay serve` checks this before it starts anything; the API process can check it too (this
module imports nothing heavy: core is shared by the API, the workers and the CLI).
"""

from __future__ import annotations

import ipaddress

from core.config import Settings

OPEN_HINT = (
    "set INTERPLAY_API_KEYS (comma-separated keys), or INTERPLAY_ALLOW_OPEN=1 to serve "
    "without keys on a trusted network"
)


def is_loopback(host: str) -> bool:
    """127.0.0.0/8, ::1 (bracketed or not, or IPv4-mapped) and `localhost`; anything else is not.

    A host name other than localhost may resolve anywhere, and an empty host or 0.0.0.0 / ::
    listens on every interface, so all of those count as exposed.
    """
    name = host.strip().lower().removeprefix("[").removesuffix("]")
    if name == "localhost" or name.endswith(".localhost"):  # RFC 6761: always loopback
        return True
    try:
        address = ipaddress.ip_address(name.split("%", 1)[0])  # drop an IPv6 zone id
    except ValueError:
        return False
    if isinstance(address, ipaddress.IPv6Address) and address.ipv4_mapped is not None:
        return address.ipv4_mapped.is_loopback
    return address.is_loopback


def open_refusal(settings: Settings, host: str | None = None) -> str | None:
    """Why serving on `host` (default: settings.host) must be refused, or None when it may go ahead."""
    host = settings.host if host is None else host
    try:
        keys = settings.api_key_list
    except ValueError as error:  # a malformed owner:key entry (the message names no key)
        return str(error)
    if keys or settings.allow_open or is_loopback(host):
        return None
    return f"refusing to serve without API keys on non-loopback host {host!r}: {OPEN_HINT}"
