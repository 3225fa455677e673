"""The lab refuses every page but its own and every client without its token (real sockets)."""

import http.client
import threading

import pytest
import viser
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from app.server import Lab
from tests.conftest import free_port, wait_for

TOKEN = "t0k3n-for-tests-only-0123456789"
PROTOCOL = f"viser-v{viser.__version__}"


@pytest.fixture(scope="module")
def lab(tmp_path_factory, tiny_checkpoints):
    lab = Lab(
        port=free_port(),
        runs_dir=tmp_path_factory.mktemp("runs"),
        checkpoints_dir=tiny_checkpoints,
        token=TOKEN,
    )
    yield lab
    lab.stop()


def _get(lab, path, headers=None):
    conn = http.client.HTTPConnection("127.0.0.1", lab.server.get_port(), timeout=10)
    conn.request("GET", path, headers={"Host": f"127.0.0.1:{lab.server.get_port()}", **(headers or {})})
    resp = conn.getresponse()
    body = resp.read()
    conn.close()
    return resp, body


def _ws(lab, origin, cookie=None, host=None):
    port = lab.server.get_port()
    headers = {"Cookie": cookie} if cookie else {}
    if host:
        headers["Host"] = host
    return connect(
        f"ws://127.0.0.1:{port}",
        origin=origin,
        subprotocols=[PROTOCOL],
        additional_headers=headers,
        open_timeout=10,
    )


def cookie(lab):
    return f"{lab.access.cookie_name}={TOKEN}"


def test_page_needs_the_token_then_a_cookie(lab):
    resp, body = _get(lab, "/")
    assert resp.status == 403 and b"token" in body
    resp, _ = _get(lab, "/?token=wrong-token-of-same-length-xx")
    assert resp.status == 403
    resp, body = _get(lab, f"/?token={TOKEN}")
    assert resp.status == 200 and b'url=/"' in body  # a page that reloads `/`, now same-site
    set_cookie = resp.getheader("Set-Cookie")
    assert set_cookie.startswith(cookie(lab)) and "HttpOnly" in set_cookie and "SameSite=Strict" in set_cookie
    resp, body = _get(lab, "/", {"Cookie": cookie(lab)})
    assert resp.status == 200 and b"<html" in body.lower()
    assert lab.url.endswith(f"/?token={TOKEN}")


def test_foreign_host_is_refused_dns_rebinding(lab):
    resp, _ = _get(lab, f"/?token={TOKEN}", {"Host": f"evil.example:{lab.server.get_port()}"})
    assert resp.status == 403


def test_websocket_from_another_origin_or_without_token_is_refused(lab):
    own = f"http://127.0.0.1:{lab.server.get_port()}"
    with pytest.raises(InvalidStatus) as e:
        _ws(lab, "http://evil.example", cookie(lab))  # a page of another site, even with the cookie
    assert e.value.response.status_code == 403
    with pytest.raises(InvalidStatus) as e:
        _ws(lab, None, cookie(lab))  # no Origin: not a page of the lab
    assert e.value.response.status_code == 403
    with pytest.raises(InvalidStatus) as e:
        _ws(lab, own)  # the lab's origin, but no token
    assert e.value.response.status_code == 403
    with pytest.raises(InvalidStatus) as e:
        _ws(lab, own, f"{lab.access.cookie_name}=not-the-token")
    assert e.value.response.status_code == 403


def test_an_upgrade_header_list_is_still_a_websocket_for_the_checks(lab):
    from websockets.datastructures import Headers
    from websockets.http11 import Request

    port = lab.server.get_port()
    headers = Headers()
    headers["Host"] = f"127.0.0.1:{port}"
    headers["Upgrade"] = "websocket, foo"
    headers["Origin"] = "http://evil.example"
    headers["Cookie"] = cookie(lab)
    refused = lab.access.check(Request("/", headers))
    assert refused is not None and refused.status_code == 403 and b"origin" in refused.body


def _camera_message() -> bytes:
    """What a viser page sends once it has drawn: its camera. viser counts a client as
    connected (and calls the lab's on_client_connect) only from this message on."""
    import msgspec
    from viser import _messages

    camera = _messages.ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0),
        position=(0.0, 0.0, 1.0),
        fov=1.0,
        near=0.01,
        far=100.0,
        image_height=420,
        image_width=640,
        look_at=(0.0, 0.0, 0.0),
        up_direction=(0.0, 0.0, 1.0),
    )
    return msgspec.msgpack.encode(camera.as_serializable_dict())


def test_websocket_with_the_token_from_the_labs_page_gets_a_session(lab):
    own = f"http://127.0.0.1:{lab.server.get_port()}"
    before = set(lab.sessions)
    with _ws(lab, own, cookie(lab)) as ws:
        first = ws.recv(timeout=20)  # viser starts streaming the scene and GUI at once
        assert len(first) > 0
        ws.send(_camera_message())
        reader = threading.Thread(target=lambda: [None for _ in ws], daemon=True)  # read as a page does
        reader.start()
        assert wait_for(lambda: len(set(lab.sessions) - before) == 1, 60), lab.sessions
        (new,) = set(lab.sessions) - before
        session = lab.sessions[new]
        assert session.client.client_id == new  # a session of its own, for this client
        session.wait_idle()
        assert session.sim.env_name == "push" and session.agent_name == "push-objgrip-futureactual"
    assert wait_for(lambda: set(lab.sessions) == before, 30)  # and it ends with the socket


def test_no_token_is_loopback_only(tmp_path):
    with pytest.raises(ValueError, match="loopback only"):
        Lab(host="0.0.0.0", port=free_port(), runs_dir=tmp_path, no_token=True)
    with pytest.raises(ValueError, match="16 characters"):
        Lab(port=free_port(), runs_dir=tmp_path, token="short")
    with pytest.raises(ValueError, match="URL and a cookie"):
        Lab(port=free_port(), runs_dir=tmp_path, token="has spaces; and=semicolons")


def test_a_read_only_lab_offers_no_launch_or_cancel(tmp_path, tiny_checkpoints):
    from tests.conftest import HeadlessClient

    lab = Lab(port=free_port(), runs_dir=tmp_path / "runs", checkpoints_dir=tiny_checkpoints, read_only=True)
    try:
        s = lab.new_session(HeadlessClient(lab.server))
        s.wait_idle()
        panel = s.jobs_panel
        assert panel.launch.disabled and panel.cancel_btn.disabled
        panel._launch()  # a raw client can still send the click: refused in the handler too
        s.wait_idle()
        assert "read-only" in s.ui.message.content
        assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())
        assert s.policy is not None  # inspecting and playing still work
        s.close()
    finally:
        lab.stop()


@pytest.mark.parametrize(
    "host, ours",
    [
        ("127.0.0.1:8150", True),
        ("localhost", True),
        ("[::1]:8150", True),
        ("127.0.0.1:8150@evil.example", False),
        ("[::1]evil.example", False),
        ("localhost.", False),
        ("127.0.0.1 :8150", False),
        ("", False),
    ],
)
def test_only_a_well_formed_loopback_host_is_ours(host, ours):
    from websockets.datastructures import Headers
    from websockets.http11 import Request

    from app.access import AccessPolicy

    headers = Headers()
    headers["Host"] = host
    refusal = AccessPolicy(token=TOKEN, loopback=True, port=8150).check(Request("/", headers))
    assert refusal is not None  # no token in either case; what differs is the reason
    assert (b"is not this lab's" not in refusal.body) == ours, refusal.body


def test_two_host_or_origin_headers_are_a_bad_request_not_a_crash():
    from websockets.datastructures import Headers
    from websockets.http11 import Request

    from app.access import AccessPolicy

    for doubled in ("Host", "Origin"):
        headers = Headers()
        headers["Host"] = "127.0.0.1:8150"
        headers["Upgrade"] = "websocket"
        headers["Origin"] = "http://127.0.0.1:8150"
        headers[doubled] = headers[doubled]  # Headers appends: now two of them
        refusal = AccessPolicy(token=TOKEN, loopback=True, port=8150).check(Request("/", headers))
        assert refusal is not None and refusal.status_code == 400, doubled
