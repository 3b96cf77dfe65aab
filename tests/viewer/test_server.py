"""The viewer's HTTP API: only scan ids of the sheet (exactly), never paths; one landmark
writer per scan; the body limit for every Content-Length; a 4xx with a message (and no
absolute path) for every bad request; landmarks off the surface refused; a model file that
cannot be read named."""

import json
import socket
import threading
from urllib.parse import urlparse

import numpy as np
import pytest

from i3dmm import io
from tests.support.viewer import built_project, get, get_json, post, start_server


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    return built_project(tmp_path_factory, "viewer-server")


@pytest.fixture(scope="module")
def project(built):
    from i3dmm.viewer.scans import load_project

    return load_project(built / "config" / "config.yaml", built)


@pytest.fixture(scope="module")
def server(project, one_thread):
    url, stop = start_server(project)
    yield url
    stop()


def raw_request(url: str, head: str, body: bytes = b"") -> tuple[int, dict]:
    """Send a hand-written request (any headers) -> status and JSON body."""
    u = urlparse(url)
    with socket.create_connection((u.hostname, u.port), timeout=30) as s:
        s.sendall(head.encode() + b"\r\n\r\n" + body)
        s.shutdown(socket.SHUT_WR)
        data = b""
        while chunk := s.recv(65536):
            data += chunk
    header, _, payload = data.partition(b"\r\n\r\n")
    return int(header.split()[1]), json.loads(payload)


def landmarks_body(doc: dict) -> dict:
    return {"face_3d": doc["face_3d"], "ears_3d": doc["ears_3d"]}


def test_api_refuses_unknown_scans_and_paths(server, built):
    files = sorted((built / "data").rglob("*"))
    before = {p: p.read_bytes() for p in files if p.is_file()}
    body = {"face_3d": np.zeros((8, 3)).tolist(), "ears_3d": {"left": None, "right": None}}
    for scan in ("nope", "..%2F..%2Fconfig%2Fconfig", "%2Fetc%2Fpasswd", "t0%2F..%2Fa0", "t"):
        code, out = post(f"{server}/api/scans/{scan}/landmarks", body)
        assert code == 404, (scan, out)
    code, _ = post(f"{server}/api/scans/../../config/landmarks", body)
    assert code == 404
    code, out = post(f"{server}/api/scans/t0/landmarks", {"face_3d": [[0, 0]], "ears_3d": {}})
    assert code == 400 and "t0" in out["error"]
    for url in ("/static/../scans.py", "/static/%2e%2e/server.py", "/api/scans/t0/../../x"):
        assert get(server + url) == 404
    after = {p: p.read_bytes() for p in sorted((built / "data").rglob("*")) if p.is_file()}
    assert after == before  # nothing written, nothing added


def test_concurrent_saves_of_one_scan_all_land_with_their_own_backups(server, built):
    path = built / "data" / "scans" / "a0" / "landmarks.json"
    old = io.read_json(path)
    mesh = io.load_mesh(built / "data" / "scans" / "a0" / "mesh.ply")
    docs = []
    for k in range(20):  # each save moves the left ear's first point to another vertex
        doc = json.loads(json.dumps(old))
        doc["ears_3d"]["left"][0] = np.asarray(mesh.vertices[k * 37], dtype=float).tolist()
        docs.append(doc)
    codes = [None] * len(docs)

    def save(k):
        codes[k] = post(f"{server}/api/scans/a0/landmarks", landmarks_body(docs[k]))[0]

    threads = [threading.Thread(target=save, args=(k,)) for k in range(len(docs))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert codes == [200] * len(docs)
    backups = sorted(path.parent.glob("landmarks.json.bak*"))
    assert len(backups) == len(docs)  # one backup per save, none overwritten
    contents = [io.read_json(p) for p in backups] + [io.read_json(path)]
    lefts = sorted(json.dumps(c["ears_3d"]["left"][0]) for c in contents)
    expected = sorted(json.dumps(d["ears_3d"]["left"][0]) for d in [old, *docs])
    assert lefts == expected  # every save is in exactly one file: nothing lost
    assert not [p for p in path.parent.iterdir() if p.name.startswith(".")]  # no temporaries


def test_landmarks_off_the_surface_are_refused(server, built):
    path = built / "data" / "scans" / "b0" / "landmarks.json"
    old = io.read_json(path)
    before = path.read_bytes()
    for value in (1e30, 20.0):  # far away; 20 mm (or cm) in front of the nose
        doc = json.loads(json.dumps(old))
        if value > 1e6:
            doc["face_3d"][4] = [value, 0.0, 0.0]
        else:
            doc["face_3d"][4] = (np.asarray(doc["face_3d"][4]) * 1.0 + [0, 0, value]).tolist()
        code, out = post(f"{server}/api/scans/b0/landmarks", landmarks_body(doc))
        assert code == 400 and "nose" in out["error"] and "off the surface" in out["error"]
    assert path.read_bytes() == before
    assert post(f"{server}/api/scans/b0/landmarks", landmarks_body(old))[0] == 200  # unchanged


@pytest.mark.parametrize(
    ("length", "body", "code", "words"),
    [
        ("-1", b"{}", 400, "Content-Length"),
        ("abc", b"{}", 400, "Content-Length"),
        ("99999999999", b"", 413, "limit"),
        (str(2 << 20), b"", 413, "limit"),
        ("10", b"{}", 400, "ended"),
        (None, b"[" * 200000 + b"]" * 200000, 400, "nested"),
        (None, b"\xff\xfe{", 400, "not JSON"),
        (None, b"[1, 2]", 400, "object"),
    ],
)
def test_bad_requests_get_a_4xx_with_a_message(server, length, body, code, words):
    length = str(len(body)) if length is None else length
    head = f"POST /api/model/base HTTP/1.1\r\nHost: x\r\nContent-Length: {length}\r\n"
    head += "Content-Type: application/json\r\nConnection: close"
    status, out = raw_request(server, head, body)
    assert status == code and words in out["error"], out


def test_error_bodies_name_no_absolute_path(server, built):
    mesh = built / "data" / "scans" / "a1" / "mesh.ply"
    moved = mesh.with_name("elsewhere.ply")
    mesh.rename(moved)
    try:
        code, out = get_json(f"{server}/api/scans/a1")
    finally:
        moved.rename(mesh)
    assert 400 <= code < 500 and "a1" in out["error"]
    assert str(built) not in out["error"] and "/tmp" not in out["error"], out
    from i3dmm.viewer.server import public_message

    msg = public_message(f"cannot read '{built}/data/x.ply' or '/etc/other/y.json'", built)
    assert msg == "cannot read 'data/x.ply' or 'y.json'"


def test_an_unreadable_model_is_named_and_answered(project, built, tmp_path):
    import dataclasses

    from i3dmm.viewer.server import ViewerApp, make_server

    root = tmp_path / "p"
    (root / "results" / "model").mkdir(parents=True)
    data = (built / "results" / "model" / "model.pt").read_bytes()
    (root / "results" / "model" / "model.pt").write_bytes(data[: len(data) // 2])
    app = ViewerApp(dataclasses.replace(project, root=root))
    srv = make_server(app, "127.0.0.1", 0)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    try:
        code, out = get_json(f"http://127.0.0.1:{srv.server_address[1]}/api/model")
    finally:
        srv.shutdown()
        srv.server_close()
    assert code == 409 and out["error"].startswith("results/model/model.pt cannot be read")
    assert str(root) not in out["error"]


def test_a_stale_head_request_is_cancelled(server, project):
    base = {"base": {"kind": "mean"}, "client": "page-1"}
    res = project.apps.viewer.coarse_resolution
    code, out = post(f"{server}/api/model/mesh", base | {"seq": 2, "resolution": res})
    assert code == 200 and out["mesh"]["positions"]
    code, out = post(f"{server}/api/model/mesh", base | {"seq": 1, "resolution": res})
    assert code == 200 and out == {"cancelled": True}  # an older request of the same page
    code, out = post(
        f"{server}/api/model/mesh", base | {"client": "page-2", "seq": 1, "resolution": res}
    )
    assert code == 200 and "mesh" in out  # another page is not affected
    code, out = post(f"{server}/api/model/mesh", {"base": {"kind": "mean"}, "resolution": 7})
    assert code == 400 and "resolution" in out["error"]
    _, base_coef = post(f"{server}/api/model/base", {"base": {"kind": "mean"}})
    code, out = post(
        f"{server}/api/model/codes", {"base": {"kind": "mean"}, "offsets": {"geo_id": [1.0]}}
    )
    c0 = base_coef["coefficients"]["geo_id"][0]
    assert code == 200 and out["coefficients_sd"]["geo_id"][0] == pytest.approx(c0 + 1, abs=1e-4)
