"""Fixtures of the deploy tests: a multi-host layout in network namespaces."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest

from bus.errors import UserError
from instruments.netns import Layout, NetnsRig, ensure_nft, unavailable


def netns_or_skip() -> None:
    """Skip the test, with the reason, where namespaces or nft cannot be had (not root,
    no iproute2, no namespaces in this kernel or container, no Debian mirror for nft)."""
    why = unavailable()
    if why:
        pytest.skip(f"network namespaces: {why}")
    try:
        ensure_nft()  # installs Debian's nftables on a fresh machine (root)
    except UserError as exc:
        pytest.skip(str(exc))


@pytest.fixture
def netns_rig() -> Iterator[NetnsRig]:
    """The default layout (plant+supervisor, lane_A, lane_B, virtual) plus a ``tool`` host,
    made for one test and removed after it, under a name of this process's own."""
    netns_or_skip()
    with NetnsRig(Layout(name=f"t{os.getpid() % 10**7}", extra=("tool",))) as rig:
        yield rig


@pytest.fixture(scope="module")
def netns_ready() -> None:
    """Skip the module, with the reason, unless namespaces and nft can be used here."""
    netns_or_skip()
