"""The demo's share URL on a public address (MTNET_PUBLIC_URL): behind a proxy, or from a container."""

import pytest
from pydantic import ValidationError

from server.demo import demo_urls
from server.settings import Settings, load_settings


def test_share_url_uses_the_public_address_when_set():
    urls = dict(demo_urls("0.0.0.0", 8000, "T0k", "https://demo.example.org/"))
    assert urls["Share (carries the token)"] == "https://demo.example.org/?token=T0k"
    assert urls["Predict"] == "http://127.0.0.1:8000/?token=T0k"  # this machine's own link is unchanged


def test_public_address_on_loopback_without_token():
    # a reverse proxy on the same machine: the server binds loopback, no token, the proxy's address is shared
    assert dict(demo_urls("127.0.0.1", 8000, None, "https://demo.example.org/mt"))["Public"] == "https://demo.example.org/mt/"


def test_public_url_from_the_environment(monkeypatch):
    monkeypatch.setenv("MTNET_PUBLIC_URL", "http://robots.lab:8080/")
    assert load_settings(None).public_url == "http://robots.lab:8080"


@pytest.mark.parametrize("bad", ["demo.example.org", "ftp://demo.example.org", "https://", "https://x.org/?token=1"])
def test_a_malformed_public_url_is_refused_with_the_reason(bad):
    with pytest.raises(ValidationError, match="public_url must be an http"):
        Settings(public_url=bad)


@pytest.mark.parametrize("host, here", [
    ("127.0.0.1", "http://127.0.0.1:8000/"), ("localhost", "http://127.0.0.1:8000/"), ("0.0.0.0", "http://127.0.0.1:8000/"),
    ("127.0.0.2", "http://127.0.0.2:8000/"), ("::1", "http://[::1]:8000/"),  # once 127.0.0.1, where nothing listens
])  # fmt: skip
def test_the_printed_links_reach_the_address_the_server_listens_on(host, here):
    assert dict(demo_urls(host, 8000, None))["Predict"] == here


def test_port_0_is_refused_rather_than_printed():
    """uvicorn binds a free port for 0, but every link printed named port 0."""
    from server.settings import url_host

    with pytest.raises(ValidationError, match="port"):
        Settings(port=0)
    assert url_host("::1") == "[::1]" and url_host("fe80::1") == "[fe80::1]" and url_host("10.0.0.2") == "10.0.0.2"
