"""A URL ``--out`` shared by machines taking turns (each its own staging folder), with a fake
per-image pipeline: the build driver, the staging folder's settling and the uploads are real."""

from __future__ import annotations

import hashlib
import io
import itertools
import os
from concurrent.futures import Future

import fsspec
import pyarrow.parquet as pq
import pytest

from flows import build_assets as fb
from signscale.build import run as br
from signscale.build.inputs import read_bytes
from signscale.build.pipeline import BuildContext, ImageResult
from signscale.build.remote import RemoteRun


def _fake_image(it, ctx) -> ImageResult:
    r = ImageResult(key=it.key, image=it.rel, sha256=it.sha256)
    if it.problem:  # found while planning, as process_image records it
        r.failures.append({"image": it.rel, "stage": "load", "error": "unreadable", "message": it.problem})
        return r
    try:
        read = hashlib.sha256(read_bytes(it, 1 << 20)).hexdigest()  # what the worker read
    except Exception as exc:  # a read failing in the worker, recorded as process_image does
        r.sha256 = None
        r.failures.append({"image": it.rel, "stage": "load", "error": "unreadable", "message": repr(exc)})
        return r
    sid = f"{it.key[:16]}-0"
    r.signs.append({"image": it.rel, "sign_id": sid, "basis": f"texture={ctx.texture}", "status": "ok",
                    "asset": f"assets/{sid}.glb", "input_sha256": read})
    r.parts.append({"sign_id": sid, "part_id": "board", "part": "board", "source": "detected"})
    r.assets[f"assets/{sid}.glb"] = f"made with texture={ctx.texture}".encode()
    return r


def _submit(batch, ctx, pool):
    fut: Future = Future()
    fut.set_result(br.batch_result(batch, [_fake_image(it, ctx) for it in batch], 0.0))
    return fut


@pytest.fixture
def url(tmp_path, monkeypatch):
    """(images URL, out URL, memory fs, on(machine)): three images on the memory filesystem."""
    monkeypatch.setattr(BuildContext, "resources", lambda self, refresh=False: {})
    fs = fsspec.filesystem("memory")
    tag = f"{os.getpid()}-{tmp_path.name}"
    for i in range(3):
        fs.pipe_file(f"/in-{tag}/im{i}.jpg", b"jpeg %d" % i)

    def on(machine: str) -> None:
        monkeypatch.setenv("SIGNSCALE_HOME", str(tmp_path / machine))

    on("a")
    yield f"memory://in-{tag}", f"memory://out-{tag}", fs, on
    for d in (f"/in-{tag}", f"/out-{tag}"):
        if fs.exists(d):
            fs.rm(d, recursive=True)


def _build(images, out, batch_size=1, **kw) -> dict:
    return fb.run_build(images, out, workers=1, executor="threads", batch_size=batch_size, submit=_submit, **kw)


def _url_consistent(fs, out) -> int:
    """The URL's signs.parquet refers only to GLBs that are there; returns its row count."""
    base = out.split("://", 1)[1]
    signs = pq.read_table(io.BytesIO(fs.cat_file(f"/{base}/signs.parquet"))).to_pylist()
    missing = [s["asset"] for s in signs if s["asset"] and not fs.exists(f"/{base}/{s['asset']}")]
    assert missing == []
    return len(signs)


def _url_rows(fs, out) -> list[tuple[str, str, str]]:
    """(image, what its row says made it, what its GLB on the URL says made it) per sign."""
    base = out.split("://", 1)[1]
    signs = pq.read_table(io.BytesIO(fs.cat_file(f"{base}/signs.parquet"))).to_pylist()
    return sorted((s["image"], s["basis"], fs.cat_file(f"{base}/{s['asset']}").decode()) for s in signs)


def test_a_pulled_batch_retired_elsewhere_is_not_uploaded_again(url):
    images, out, fs, on = url
    assert _build(images, out)["processed"] == 3  # machine a
    on("b")
    assert _build(images, out)["processed"] == 0  # b pulls a's batches
    on("a")
    assert _build(images, out, texture=True)["processed"] == 3  # a retires them for other settings
    on("b")
    r = _build(images, out)  # b's staging folder holds the pulled, now retired, batches
    assert r["processed"] == 3 and r["changed_settings"] == 3
    assert _url_rows(fs, out) == [(f"im{i}.jpg", "texture=False", "made with texture=False") for i in range(3)]


def test_an_unuploaded_batch_whose_inputs_another_machine_redid_is_dropped(url, monkeypatch):
    images, out, fs, on = url
    _a_killed_then_b_redid(url, monkeypatch)  # a's second batch is here, never uploaded
    r = _build(images, out, texture=True)
    assert r["processed"] == 0
    assert _url_rows(fs, out) == [(f"im{i}.jpg", "texture=True", "made with texture=True") for i in range(3)]


def test_an_input_removed_then_restored_on_a_url_keeps_its_glbs(url):
    images, out, fs, on = url
    base_in = images.split("://", 1)[1]
    assert _build(images, out)["processed"] == 3
    data = fs.cat_file(f"{base_in}/im1.jpg")
    fs.rm(f"{base_in}/im1.jpg")
    r = _build(images, out)
    assert r["inputs_removed"] == 1 and [row[0] for row in _url_rows(fs, out)] == ["im0.jpg", "im2.jpg"]
    fs.pipe_file(f"{base_in}/im1.jpg", data)
    on("b")  # another machine: what it pulls from the URL no longer holds im1
    assert _build(images, out)["processed"] == 1
    assert _url_rows(fs, out) == [(f"im{i}.jpg", "texture=False", "made with texture=False") for i in range(3)]
    on("a")  # the first machine's staging folder agrees
    assert _build(images, out)["processed"] == 0
    assert len(_url_rows(fs, out)) == 3


def test_object_names_with_a_double_colon_are_read_as_themselves(url, tmp_path):
    """``::`` chains URLs in fsspec; an object named ``x.jpg::2.jpg`` (legal on S3 and GCS) must
    be read as that object, not as ``x.jpg``, and ``y::z.jpg`` must not be a read failure."""
    from signscale.build.inputs import list_images

    images, _, fs, _ = url
    base = fs._strip_protocol(images)
    names = {"x.jpg": b"the x", "x.jpg::2.jpg": b"another object", "y::z.jpg": b"a third"}
    for name, data in names.items():
        fs.pipe_file(f"{base}/odd/{name}", data)
    listed = {it.rel: it for it in list_images(images) if it.rel.startswith("odd/")}
    assert {rel: read_bytes(it, 1 << 20) for rel, it in listed.items()} == {f"odd/{k}": v for k, v in names.items()}
    r = _build(images, f"{tmp_path}/out")
    assert r["processed"] == 6 and r["failures"] == 0
    shas = {s["image"]: s["input_sha256"] for s in pq.read_table(f"{tmp_path}/out/signs.parquet").to_pylist()}
    assert {k: shas[f"odd/{k}"] for k in names} == {k: hashlib.sha256(v).hexdigest() for k, v in names.items()}


class _BackendError(Exception):
    """What an object store's client raises for one failed request (not an OSError)."""


def test_a_store_error_that_is_not_an_oserror_is_that_inputs_row(url, tmp_path, monkeypatch):
    from fsspec.implementations.memory import MemoryFileSystem

    images, _, fs, _ = url
    real = MemoryFileSystem._open

    def flaky(self, path, mode="rb", **kw):
        if path.endswith("im1.jpg"):
            raise _BackendError("503 Service Unavailable")
        return real(self, path, mode, **kw)

    monkeypatch.setattr(MemoryFileSystem, "_open", flaky)
    r = _build(images, f"{tmp_path}/out")
    assert r["processed"] == 3 and r["signs"] == 2 and r["failures"] == 1
    (f,) = pq.read_table(f"{tmp_path}/out/failures.parquet").to_pylist()
    assert (f["image"], f["stage"]) == ("im1.jpg", "load") and "_BackendError: 503" in f["message"]


def test_read_failures_are_oserrors_and_for_urls_any_exception():
    from signscale.build.inputs import InputItem, read_failure

    local, remote = InputItem("a.jpg", "/data/a.jpg"), InputItem("a.jpg", "gs://b/a.jpg")
    assert read_failure(local, PermissionError(13, "Permission denied")) == "Permission denied"
    assert read_failure(remote, _BackendError("503")) == "_BackendError: 503"
    assert read_failure(local, RuntimeError("a bug")) is None  # raised: not an input's problem
    assert read_failure(remote, KeyboardInterrupt()) is None


def test_a_read_failure_is_keyed_by_its_kind_not_its_whole_message():
    from signscale.build.inputs import InputItem, read_failure_kind

    local, remote = InputItem("a.jpg", "/data/a.jpg"), InputItem("a.jpg", "gs://b/a.jpg")
    assert read_failure_kind(local, PermissionError(13, "Permission denied")) == "Permission denied"
    a = _BackendError("503 Slow Down (request id 4442587FB7D0A2F9, Fri, 25 Dec 2026 02:17:48 GMT)")
    b = _BackendError("503 Slow Down (request id 9F2A0D7BF7852444, Sat, 26 Dec 2026 03:01:12 GMT)")
    assert read_failure_kind(remote, a) == read_failure_kind(remote, b) == "_BackendError 503"
    assert read_failure_kind(remote, _BackendError("An error occurred (403) when calling GetObject")) \
        == "_BackendError 403"
    assert read_failure_kind(remote, TimeoutError("read timed out after 30.5 s")) == "TimeoutError"
    assert read_failure_kind(remote, ConnectionResetError(104, "Connection reset by peer")) \
        == "ConnectionResetError [Errno 104]"
    # s3fs-style: an OSError with an errno whose text names the request
    assert read_failure_kind(remote, OSError(5, "503 Slow Down, RequestId: 4442587FB7D0A2F9")) \
        == read_failure_kind(remote, OSError(5, "503 Slow Down, RequestId: 9F2A0D7BF7852444")) == "OSError [Errno 5] 503"
    assert read_failure_kind(local, OSError("a local error without errno")) == "a local error without errno"


def test_a_local_read_failure_keeps_the_key_it_had(monkeypatch):
    """A local file's failed read is keyed as before session 25 (its whole problem text), so
    run folders made then are not redone."""
    from signscale.build.inputs import InputItem

    def denied(item, limit):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(br, "sha256_input", denied)
    planned = br._item_key(InputItem("sub/a.jpg", "/data/sub/a.jpg"))
    assert planned.problem == "cannot read: Permission denied"
    assert planned.key == hashlib.sha256("sub/a.jpg\0problem\0cannot read: Permission denied".encode()).hexdigest()


def test_a_store_error_with_a_new_request_id_each_time_changes_nothing(url, tmp_path, monkeypatch):
    """An object that fails with the same error on every build, its message naming a new request
    id each time, keeps its one failure row: no batch replaced, no table rewritten."""
    from fsspec.implementations.memory import MemoryFileSystem

    images, _, fs, _ = url
    real, calls = MemoryFileSystem._open, itertools.count()

    def flaky(self, path, mode="rb", **kw):
        if path.endswith("im1.jpg"):
            raise _BackendError(f"503 Slow Down (request id {next(calls):016X}{os.urandom(4).hex()})")
        return real(self, path, mode, **kw)

    monkeypatch.setattr(MemoryFileSystem, "_open", flaky)
    out = f"{tmp_path}/out"
    assert _build(images, out)["failures"] == 1
    first = pq.read_table(f"{out}/failures.parquet").to_pylist()
    records = sorted(os.listdir(f"{out}/.batches"))
    for _ in range(2):
        r = _build(images, out)
        assert r["processed"] == 0 and r["inputs_removed"] == 0
    assert pq.read_table(f"{out}/failures.parquet").to_pylist() == first
    assert sorted(os.listdir(f"{out}/.batches")) == records and records


@pytest.fixture
def many(url):
    """The ``url`` fixture with 9 images instead of 3 (batches of 3 hold several inputs)."""
    images, out, fs, on = url
    base = fs._strip_protocol(images)
    for i in range(3, 9):
        fs.pipe_file(f"{base}/im{i}.jpg", b"jpeg %d" % i)
    return images, out, fs, on


def test_a_batch_replaced_on_one_machine_is_replaced_on_the_others(many):
    """Machine a forgets a removed input (its batch replaced by one without it); machine b,
    whose staging folder holds the old batch, sees it retired and pulls the replacement, so when
    the input comes back b processes it again instead of pointing at a pruned GLB."""
    images, out, fs, on = many
    base = fs._strip_protocol(images)
    assert _build(images, out, batch_size=3)["processed"] == 9  # machine a
    on("b")
    assert _build(images, out, batch_size=3)["processed"] == 0  # b pulls a's batches
    data = fs.cat_file(f"{base}/im4.jpg")
    fs.rm(f"{base}/im4.jpg")
    on("a")
    assert _build(images, out, batch_size=3)["inputs_removed"] == 1 and _url_consistent(fs, out) == 8
    fs.pipe_file(f"{base}/im4.jpg", data)
    on("b")
    assert _build(images, out, batch_size=3)["processed"] == 1
    assert _url_consistent(fs, out) == 9


def test_a_build_killed_before_uploading_a_replacement_leaves_the_url_right(many, monkeypatch):
    images, out, fs, on = many
    base = fs._strip_protocol(images)
    assert _build(images, out, batch_size=3)["processed"] == 9
    data = fs.cat_file(f"{base}/im4.jpg")
    fs.rm(f"{base}/im4.jpg")
    real = RemoteRun.push_replacement

    def killed(self, *a, **kw):
        raise KeyboardInterrupt("killed after planning, before the replacement's upload")

    monkeypatch.setattr(RemoteRun, "push_replacement", killed)
    with pytest.raises(KeyboardInterrupt):
        _build(images, out, batch_size=3)
    monkeypatch.setattr(RemoteRun, "push_replacement", real)
    assert _build(images, out, batch_size=3)["processed"] == 0
    assert _url_consistent(fs, out) == 8
    staged = RemoteRun(out).local.root  # this machine's own GLBs stay (they are its inputs')
    signs = pq.read_table(staged / "signs.parquet").to_pylist()
    assert len(signs) == 8 and all((staged / s["asset"]).is_file() for s in signs)
    fs.pipe_file(f"{base}/im4.jpg", data)
    on("b")  # a fresh machine trusts what the URL holds
    assert _build(images, out, batch_size=3)["processed"] == 1
    assert _url_consistent(fs, out) == 9


def test_a_removed_input_and_new_settings_in_one_build_on_a_url(many):
    """The batch replaced for the removed input is then retired for the new settings: the
    build neither uploads a record it no longer has nor leaves stale batches behind."""
    images, out, fs, on = many
    base = fs._strip_protocol(images)
    assert _build(images, out, batch_size=3)["processed"] == 9
    fs.rm(f"{base}/im4.jpg")
    r = _build(images, out, batch_size=3, texture=True)
    assert r["inputs_removed"] == 1 and r["changed_settings"] == 8 and r["processed"] == 8
    assert _url_rows(fs, out) == [(f"im{i}.jpg", "texture=True", "made with texture=True")
                                  for i in range(9) if i != 4]
    on("b")
    assert _build(images, out, batch_size=3, texture=True)["processed"] == 0


def _kill_second_upload(monkeypatch):
    """Machine a's build is killed between its second batch's local commit and its upload."""
    real = RemoteRun.push_batch
    calls = []

    def killed(self, *a, **kw):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt("killed between the local commit and the upload")
        return real(self, *a, **kw)

    monkeypatch.setattr(RemoteRun, "push_batch", killed)
    return real


def _a_killed_then_b_redid(url, monkeypatch) -> None:
    """Machine a killed before its second batch's upload; machine b then processes every input
    with other settings; back on machine a."""
    images, out, fs, on = url
    real = _kill_second_upload(monkeypatch)
    with pytest.raises(KeyboardInterrupt):
        _build(images, out)
    monkeypatch.setattr(RemoteRun, "push_batch", real)
    on("b")
    assert _build(images, out, texture=True)["processed"] == 3
    on("a")


def test_a_damaged_staged_copy_of_a_url_record_is_read_from_the_url(url, monkeypatch):
    images, out, fs, on = url
    real = _kill_second_upload(monkeypatch)
    with pytest.raises(KeyboardInterrupt):
        _build(images, out)
    monkeypatch.setattr(RemoteRun, "push_batch", real)
    staged = RemoteRun(out).local.batches
    pushed = sorted(p for p in staged.glob("*.done.json") if (staged / (p.name[:-10] + ".pushed")).exists())
    pushed[0].write_bytes(b"")  # a power loss emptied this machine's copy of an uploaded record
    with pytest.warns(br.DamagedRecordWarning):  # the empty copy is read from the URL meanwhile
        r = _build(images, out)  # the unuploaded batch is uploaded, the damaged copy's batch redone
    assert r["processed"] == 2 and _url_consistent(fs, out) == 3
    assert _build(images, out)["processed"] == 0


def test_a_store_error_reading_the_urls_records_stops_before_anything_is_uploaded(url, monkeypatch):
    """Another machine's record that cannot be read (throttling, a 503) must not count as empty:
    the stale local batch would then be uploaded over that machine's GLBs."""
    from fsspec.implementations.memory import MemoryFileSystem

    images, out, fs, on = url
    _a_killed_then_b_redid(url, monkeypatch)
    real_cat = MemoryFileSystem.cat_file

    def throttled(self, path, *a, **kw):
        if path.endswith(".done.json"):
            raise _BackendError("503 SlowDown")
        return real_cat(self, path, *a, **kw)

    monkeypatch.setattr(MemoryFileSystem, "cat_file", throttled)
    with pytest.raises(_BackendError):
        _build(images, out, texture=True)
    monkeypatch.setattr(MemoryFileSystem, "cat_file", real_cat)
    assert _url_rows(fs, out) == [(f"im{i}.jpg", "texture=True", "made with texture=True") for i in range(3)]
    assert _build(images, out, texture=True)["processed"] == 0
    assert _url_rows(fs, out) == [(f"im{i}.jpg", "texture=True", "made with texture=True") for i in range(3)]


def test_a_pull_syncs_its_records_before_they_are_renamed_into_place(url, monkeypatch):
    from signscale import schema

    images, out, fs, on = url
    _build(images, out)
    on("b")
    events: list[str] = []
    real_sync, real_replace = schema.sync_files, type(RemoteRun(out).local.root).replace
    monkeypatch.setattr(schema, "sync_files", lambda paths: (events.append(
        "sync " + ",".join(sorted({str(p).rsplit(".", 1)[-1] for p in paths}))), real_sync(paths))[1])

    def replace(self, target):
        events.append("rename " + str(target).rsplit(".", 1)[-1])
        return real_replace(self, target)

    monkeypatch.setattr(type(RemoteRun(out).local.root), "replace", replace)
    RemoteRun(out).pull()
    first_record = events.index("rename json")
    assert "sync pull" in events[:first_record] and "sync parquet" in events[:first_record]


def _staged_glbs_missing(out) -> list[str]:
    staged = RemoteRun(out).local.root
    signs = pq.read_table(staged / "signs.parquet").to_pylist()
    return [s["image"] for s in signs if s["asset"] and not (staged / s["asset"]).is_file()]


def _unreadable(monkeypatch, name: str) -> None:
    from fsspec.implementations.memory import MemoryFileSystem

    real = MemoryFileSystem._open

    def flaky(self, path, mode="rb", **kw):
        if path.endswith(name):
            raise _BackendError("503")
        return real(self, path, mode, **kw)

    monkeypatch.setattr(MemoryFileSystem, "_open", flaky)


def _killed_in(monkeypatch, method: str) -> None:
    def killed(self, *a, **kw):
        raise KeyboardInterrupt(f"killed in {method}")

    monkeypatch.setattr(RemoteRun, method, killed)


def test_a_replacement_of_a_replacement_killed_before_its_upload(many, monkeypatch):
    """One plan replaces a batch twice (an input removed, then new settings while another input
    of it is unreadable); killed before the upload, the next build finishes it from the batch
    the URL still holds, and this machine keeps its GLBs."""
    images, out, fs, on = many
    base = fs._strip_protocol(images)
    assert _build(images, out, batch_size=3)["processed"] == 9
    fs.rm(f"{base}/im4.jpg")
    _unreadable(monkeypatch, "im3.jpg")
    real = RemoteRun.push_replacement
    _killed_in(monkeypatch, "push_replacement")
    with pytest.raises(KeyboardInterrupt):
        _build(images, out, batch_size=3, texture=True)
    monkeypatch.setattr(RemoteRun, "push_replacement", real)
    _build(images, out, batch_size=3, texture=True)
    assert _url_consistent(fs, out) == 8  # im4 gone, im3 kept
    assert _staged_glbs_missing(out) == []


def test_a_replacement_pushed_late_uploads_only_its_own_inputs_glbs(many, monkeypatch):
    """A replacement's part files are the replaced batch's and hold rows of inputs it no longer
    has; when it is uploaded with GLBs (the batch it stands for already retired on the URL), only
    its own inputs' GLBs go up, never other settings' GLBs over another machine's."""
    images, out, fs, on = many
    assert _build(images, out, batch_size=3)["processed"] == 9  # machine a
    _unreadable(monkeypatch, "im3.jpg")
    real = RemoteRun.push_replacement
    _killed_in(monkeypatch, "push_replacement")
    with pytest.raises(KeyboardInterrupt):  # new settings: im3's batch replaced by one of im3 alone
        _build(images, out, batch_size=3, texture=True)
    monkeypatch.setattr(RemoteRun, "push_replacement", real)
    on("b")  # another machine redoes everything but im3 with the new settings
    _build(images, out, batch_size=3, texture=True, force=True)
    on("a")
    _build(images, out, batch_size=3, texture=True)
    rows = _url_rows(fs, out)
    assert [r for r in rows if r[0] in ("im4.jpg", "im5.jpg")] == \
        [(f"im{i}.jpg", "texture=True", "made with texture=True") for i in (4, 5)]
    assert all(basis.split("=")[1] in glb for _, basis, glb in rows)
