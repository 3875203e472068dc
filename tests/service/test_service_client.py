"""`plana3r submit`: its intrinsics file formats, and a run against a scripted API (exit codes, downloads)."""

from __future__ import annotations

import json

import pytest

from service.client import load_intrinsics

K = {"fx": 570.0, "fy": 571.0, "cx": 320.0, "cy": 240.0}
M = [[570.0, 0.0, 320.0], [0.0, 571.0, 240.0], [0.0, 0.0, 1.0]]


@pytest.mark.parametrize(
    "text, expected",
    [
        ("570 0 320\n0 571 240\n0 0 1\n", K),
        (json.dumps(K), K),
        (json.dumps(M), K),
        (
            json.dumps([K, {"fx": 1, "fy": 2, "cx": 3, "cy": 4}]),
            [K, {"fx": 1.0, "fy": 2.0, "cx": 3.0, "cy": 4.0}],
        ),
        (json.dumps([M, M]), [K, K]),
    ],
)
def test_intrinsics_formats(tmp_path, text, expected):
    p = tmp_path / "K"
    p.write_text(text)
    assert load_intrinsics(p) == expected


def test_bad_intrinsics_file(tmp_path):
    p = tmp_path / "K.txt"
    p.write_text("1 2 3\n")
    with pytest.raises(ValueError):
        load_intrinsics(p)


class _FakeServer:
    """A scripted API for `plana3r submit`: the POST answer, then one job record per poll."""

    def __init__(self, post_status: int, polls: list[dict], files: dict[str, bytes]):
        self.post_status, self.polls, self.files = post_status, polls, files
        self.posted = ""

    def __call__(self, request):
        import httpx

        if request.method == "POST":
            self.posted = request.content.decode("latin-1")  # the multipart body
            if self.post_status != 202:
                problem = {"title": "Unprocessable", "detail": "bad K", "type": "invalid-intrinsics"}
                return httpx.Response(self.post_status, json=problem)
            return httpx.Response(202, json=_job("queued"), headers={"location": "/v1/jobs/j1"})
        if request.url.path == "/v1/jobs/j1":
            return httpx.Response(200, json=self.polls.pop(0) if len(self.polls) > 1 else self.polls[0])
        name = request.url.path.rsplit("/", 1)[-1]
        return httpx.Response(200, content=self.files[name]) if name in self.files else httpx.Response(404)


def _job(status: str, links: dict | None = None, error: dict | None = None) -> dict:
    return {"id": "j1", "status": status, "progress": {"stage": None, "fraction": 0.0},
            "links": links or {"self": "/v1/jobs/j1"}, "error": error}  # fmt: skip


def _submit(tmp_path, monkeypatch, server: _FakeServer, *extra: str) -> int:
    import functools

    import httpx

    from plana3r_cli.main import main

    monkeypatch.setattr("time.sleep", lambda s: None)
    monkeypatch.setattr(
        httpx, "Client", functools.partial(httpx.Client, transport=httpx.MockTransport(server))
    )
    for k in (0, 1):
        (tmp_path / f"im{k}.png").write_bytes(b"png%d" % k)
    images = [str(tmp_path / "im0.png"), str(tmp_path / "im1.png")]
    argv = ["submit", *images, "--server", "http://api", "--out", str(tmp_path / "out"), "--no-progress"]
    return main([*argv, *extra])


def test_submit_downloads_every_artifact_of_a_succeeded_job(tmp_path, monkeypatch, capsys):
    links = {"self": "/v1/jobs/j1", "result": "/v1/jobs/j1/result", "scene_glb": "/v1/jobs/j1/scene.glb",
             "views": [{"labels": "/v1/jobs/j1/views/0/labels.png"}]}  # fmt: skip
    files = {"result": json.dumps({"planes": [{}, {}, {}]}).encode(), "scene.glb": b"glb", "labels.png": b"L"}
    server = _FakeServer(202, [_job("running"), _job("succeeded", links)], files)
    assert _submit(tmp_path, monkeypatch, server, "--model", "tiny") == 0
    out = tmp_path / "out"
    assert (out / "scene.glb").read_bytes() == b"glb" and (out / "views/0/labels.png").read_bytes() == b"L"
    assert json.loads((out / "result.json").read_text())["planes"] == [{}, {}, {}]
    assert 'name="options"' in server.posted and '{"model": "tiny"}' in server.posted
    assert "job j1 succeeded: 3 planes, 3 files in" in capsys.readouterr().err


def test_submit_exit_codes(tmp_path, monkeypatch, capsys):
    refused = _FakeServer(422, [], {})
    assert _submit(tmp_path, monkeypatch, refused) == 2
    assert "refused: Unprocessable: bad K [invalid-intrinsics]" in capsys.readouterr().err
    failed = _FakeServer(202, [_job("failed", error={"detail": "out of memory"})], {})
    assert _submit(tmp_path, monkeypatch, failed) == 1
    assert "job j1 failed: out of memory" in capsys.readouterr().err
    assert _submit(tmp_path, monkeypatch, _FakeServer(202, [], {}), "--intrinsics", str(tmp_path / "no")) == 2
    assert "plana3r submit: [Errno 2]" in capsys.readouterr().err


def test_submit_cannot_reach_the_server(tmp_path, monkeypatch, capsys):
    import httpx

    def unreachable(request):
        raise httpx.ConnectError("connection refused")

    assert _submit(tmp_path, monkeypatch, unreachable) == 3
    assert "cannot reach http://api: connection refused" in capsys.readouterr().err
