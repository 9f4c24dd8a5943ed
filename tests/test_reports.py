"""Reports people look at, from real runs: `hil validate` on the twin (one short walk with a gyro fault) gives the
release record (SHA-256, the build id the board reported, every figure against its limit) and the HIL report,
which headless Chromium renders with no console errors and no network request; images are >= 1000 px wide; the
difference plot carries the limits, the fault timeline the injected fault and the flags; `nav --plot` and the
calibration report (mg, ppm, mrad, the Allan noise table, 12 distinct curves) render too."""

from __future__ import annotations

import hashlib
import html
import json
import shutil
import struct
import subprocess
import sys
import tempfile
import time
import urllib.request
import zlib
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
PYRANAV = [sys.executable, "-m", "pyranav"]
FAULT_AT = 6.5
FIGURES = {"top", "view3d", "height_velocity", "diff", "stance", "faults", "link"}


def png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR", path
    return struct.unpack(">II", head[16:24])


# ------------------------------------------------------------------------------------------------ Chromium (CDP)

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--remote-debugging-port=0", "--window-size=1400,1000"]


class Chromium:
    """Debian's chromium, headless, driven over the DevTools protocol (websocket-client): page load, console
    messages, exceptions, log entries and every network request are recorded."""

    def __init__(self) -> None:
        import websocket
        exe = shutil.which("chromium")
        assert exe, "chromium is not installed: `make setup` installs it (Makefile APT_PKGS)"
        self.dir = Path(tempfile.mkdtemp(prefix="pyranav-chromium-"))
        self.proc = subprocess.Popen([exe, *CHROMIUM_FLAGS, f"--user-data-dir={self.dir}", "about:blank"],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        port_file = self.dir / "DevToolsActivePort"
        t0 = time.monotonic()
        while not (port_file.exists() and len(port_file.read_text().split()) >= 2):
            assert self.proc.poll() is None, f"chromium exited with {self.proc.returncode}"
            assert time.monotonic() - t0 < 60, "chromium did not open its DevTools port in 60 s"
            time.sleep(0.1)
        port = int(port_file.read_text().split()[0])
        targets = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10))
        page = next(t for t in targets if t["type"] == "page")
        self.ws = websocket.create_connection(page["webSocketDebuggerUrl"], suppress_origin=True, timeout=120)
        self.n = 0
        self.events: list[dict] = []
        for domain in ("Runtime", "Log", "Network", "Page"):
            self.call(f"{domain}.enable")

    def call(self, method: str, **params):
        self.n += 1
        self.ws.send(json.dumps({"id": self.n, "method": method, "params": params}))
        while True:
            m = json.loads(self.ws.recv())
            if m.get("id") == self.n:
                assert "error" not in m, (method, m["error"])
                return m.get("result", {})
            self.events.append(m)

    def open(self, path: Path, timeout: float = 90.0) -> None:
        self.events.clear()
        self.call("Page.navigate", url=path.resolve().as_uri())
        t0 = time.monotonic()
        while not any(e.get("method") == "Page.loadEventFired" for e in self.events):
            assert time.monotonic() - t0 < timeout, f"{path} did not finish loading in {timeout} s"
            self.events.append(json.loads(self.ws.recv()))

    def js(self, expression: str):
        r = self.call("Runtime.evaluate", expression=expression, awaitPromise=True, returnByValue=True)
        assert "exceptionDetails" not in r, r["exceptionDetails"]
        return r["result"].get("value")

    def draw_all(self, timeout_s: float = 90.0) -> int:
        """Scroll every figure into view (they are drawn lazily, as for a reader) until all are drawn."""
        return self.js(f"""(async () => {{
            const els = [...document.querySelectorAll('.pn-plot')];
            for (const el of els) {{ el.scrollIntoView(); await new Promise(r => setTimeout(r, 50)); }}
            const t0 = Date.now();
            while (els.some(el => !el.classList.contains('js-plotly-plot') || !el.querySelector('.main-svg'))) {{
                if (Date.now() - t0 > {timeout_s * 1000}) break;
                await new Promise(r => setTimeout(r, 100));
            }}
            return els.filter(el => el.classList.contains('js-plotly-plot') && el.querySelector('.main-svg')).length;
        }})()""")

    def problems(self) -> list[str]:
        """Console errors and asserts, uncaught exceptions, error log entries: what a reader's console shows red."""
        out = []
        for e in self.events:
            m, p = e.get("method"), e.get("params", {})
            if m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
                out.append("console: " + " ".join(str(a.get("value", a.get("description"))) for a in p["args"]))
            elif m == "Runtime.exceptionThrown":
                out.append("exception: " + json.dumps(p["exceptionDetails"])[:500])
            elif m == "Log.entryAdded" and p["entry"]["level"] == "error":
                out.append(f"log: {p['entry'].get('text')} ({p['entry'].get('url', '')})")
        return out

    def requests(self) -> list[str]:
        return [e["params"]["request"]["url"] for e in self.events if e.get("method") == "Network.requestWillBeSent"]

    def close(self) -> None:
        try:
            self.ws.close()
        finally:
            self.proc.terminate()
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
            shutil.rmtree(self.dir, ignore_errors=True)


@pytest.fixture(scope="module")
def browser():
    b = Chromium()
    yield b
    b.close()


def check_page(browser: Chromium, page: Path, n_figures: int) -> None:
    browser.open(page)
    drawn = browser.draw_all()
    time.sleep(0.5)            # late console messages of the last figure
    browser.js("1")            # collects the events that arrived meanwhile
    assert drawn == n_figures, f"{page}: {drawn} of {n_figures} figures drawn"
    assert browser.problems() == [], browser.problems()
    assert browser.requests() == [page.resolve().as_uri()], "the page loaded something besides itself"


# ------------------------------------------------------------------------------------------------ a real validation

@pytest.fixture(scope="module")
def validated(tmp_path_factory):
    """`hil validate` of the twin build with a 9 s walk whose sensor 2 gyro jumps at 6.5 s."""
    from bench.boards.twin import default_binary
    fw = default_binary()
    assert fw.exists(), f"twin not built ({fw}): `make build` (make test does)"
    d = tmp_path_factory.mktemp("validate")
    scn = yaml.safe_load((REPO / "hil/scenarios/sensor_fault_triad.yaml").read_text())
    scn["name"] = "short_fault"
    scn["stream"]["max_duration_s"] = 9
    scn["stream"]["faults"][0]["start_s"] = FAULT_AT
    scn["criteria"]["fault"]["at_s"] = FAULT_AT
    (d / "short_fault.yaml").write_text(yaml.safe_dump(scn))
    rep = d / "rep"
    p = subprocess.run([*PYRANAV, "hil", "validate", str(fw), "--suite", str(d / "short_fault.yaml"), "--jobs", "1",
                        "--report", str(rep)], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout + p.stderr
    return fw, rep, p.stdout


def test_release_record_names_the_binary_and_every_figure(validated):
    fw, rep, out = validated
    v = json.loads((rep / "validation.json").read_text())
    f = v["firmware"]
    assert v["result"] == "PASS" and all(c["passed"] for c in v["checks"])
    assert f["sha256"] == hashlib.sha256(fw.read_bytes()).hexdigest() and f["size_bytes"] == fw.stat().st_size
    # the twin's build id string is "twin-" + its git hash (firmware/mk/twin.mk); the board reports its CRC-32
    assert f["build_string"] == f"twin-{v['version']['git_hash']}"
    assert f["build_id"] == v["version"]["build_id"] == zlib.crc32(f["build_string"].encode())
    assert f["build_id_hex"] == f"{f['build_id']:#010x}" and f["board"] == "twin"
    assert v["suite"]["counts"]["passed"] == 1 and v["scenarios"][0]["build_id"] == f["build_id"]
    summary = json.loads((rep / "summary.json").read_text())
    want = {c["name"]: c for c in summary["scenarios"][0]["criteria"]}
    got = {c["name"]: c for c in v["scenarios"][0]["criteria"]}
    assert set(got) == set(want) and {"fault.max_flag_delay_ms", "device_vs_reference.max_position_m"} <= set(got)
    for name, c in got.items():
        assert (c["value"], c["limit"], c["op"], c["passed"]) == (want[name]["value"], want[name]["limit"],
                                                                  want[name]["op"], want[name]["passed"])
    pos = got["device_vs_reference.max_position_m"]
    assert pos["margin"] == pytest.approx((0.05 - pos["value"]) / 0.05)
    md = (rep / "VALIDATION.md").read_text()
    assert md.startswith("# pyranav release validation: PASS")
    assert f["sha256"] in md and f["build_id_hex"] in md and f"`{f['build_string']}`" in md
    for name, c in got.items():
        assert f"| {name} | " in md and f"{c['op']} {c['limit']:.4g}" in md
    assert f["sha256"][:16] in out and f["build_id_hex"] in out
    page = (rep / "index.html").read_text()
    assert f["sha256"] in page and "href='VALIDATION.md'" in page


def test_a_record_of_another_binary_or_build_fails(validated, tmp_path):
    from hil import release
    fw, rep, _ = validated
    v = json.loads((rep / "validation.json").read_text())
    summary = json.loads((rep / "summary.json").read_text())
    other = tmp_path / "other-image"       # the same binary with its build id string overwritten
    data = fw.read_bytes()
    s = v["firmware"]["build_string"].encode()
    assert s in data
    other.write_bytes(data.replace(s, b"X" * len(s)))
    rec = release.build_record(other, v["version"], summary, "x", bench_git="g", suite_ok=True)
    assert rec["result"] == "FAIL" and rec["firmware"]["build_string"] is None
    bad = {c["name"]: c for c in rec["checks"]}["build_id_in_firmware_file"]
    assert not bad["passed"] and "did not run this file" in bad["detail"]
    assert rec["firmware"]["sha256"] != v["firmware"]["sha256"]
    summary["scenarios"][0]["figures"]["version"]["build_id"] = 12345
    rec = release.build_record(fw, v["version"], summary, "x", bench_git="g", suite_ok=True)
    same = {c["name"]: c for c in rec["checks"]}["same_build_in_every_scenario"]
    assert rec["result"] == "FAIL" and not same["passed"] and "0x00003039" in same["detail"]
    assert "NOT FOUND" in release.markdown(release.build_record(other, v["version"], summary, "x", bench_git="g",
                                                                suite_ok=True))


def test_static_images_are_at_least_1000_px_wide(validated):
    _, rep, _ = validated
    pngs = {p.stem: png_size(p) for p in (rep / "short_fault").glob("*.png")}
    assert set(pngs) == FIGURES
    assert all(w >= 1000 and h >= 300 for w, h in pngs.values()), pngs


def test_figures_carry_the_limits_the_stance_lanes_and_the_fault(validated):
    _, rep, _ = validated
    specs = json.loads((rep / "short_fault" / "figures.json").read_text())
    summary = json.loads((rep / "summary.json").read_text())
    crit = {c["name"]: c for c in summary["scenarios"][0]["criteria"]}
    diff = specs["device - reference"]["plotly"]["layout"]
    hlines = {round(s["y0"], 9) for s in diff["shapes"] if s["type"] == "line" and s["y0"] == s["y1"]}
    assert {5.0, 0.5} <= hlines      # max_position_m 0.05 m in cm, max_attitude_deg 0.5
    texts = [a["text"] for a in diff["annotations"]]
    assert "limit 5 cm" in texts and "limit 0.5 deg" in texts
    stance = specs["stance timeline"]["plotly"]["layout"]
    lanes = stance["yaxis"]["ticktext"]
    assert [t.split(" (")[0] for t in lanes] == ["truth", "reference", "device", "disagreements: 0"]
    assert stance["xaxis"]["title"]["text"] == "time (s)"
    assert "agreement 100.000 % (limit >= 99.5 %)" in html.unescape(json.dumps(stance["annotations"]))
    faults = specs["fault timeline"]["plotly"]["layout"]
    ticks = dict(zip(faults["yaxis"]["ticktext"], faults["yaxis"]["tickvals"]))
    rects = [s for s in faults["shapes"] if s["type"] == "rect"]

    def on_lane(name):
        y = ticks[name]
        return [r for r in rects if r["y0"] <= y + 0.4 and r["y1"] >= y - 0.4]
    inj = on_lane("sensor 2 injected")
    assert len(inj) == 1 and inj[0]["x0"] == pytest.approx(FAULT_AT, abs=1e-3)
    dev = on_lane("sensor 2 device")
    delay_ms = crit["fault.max_flag_delay_ms"]["value"]   # criteria and plot computed apart: they agree
    assert len(dev) == 1 and dev[0]["x0"] == pytest.approx(FAULT_AT + delay_ms / 1e3, abs=0.011)
    assert not on_lane("sensor 0 device") and not on_lane("sensor 1 reference") and on_lane("sensor 2 reference")
    vlines = sorted(round(s["x0"], 6) for s in faults["shapes"] if s["type"] == "line")
    assert vlines == [FAULT_AT, FAULT_AT + 0.2]   # the fault instant and the 200 ms deadline


def test_html_report_renders_in_headless_chromium(validated, browser):
    _, rep, _ = validated
    page = rep / "index.html"
    assert page.stat().st_size > 3_000_000, "plotly.js is inlined"
    assert "<script src" not in page.read_text()
    check_page(browser, page, len(FIGURES))
    assert browser.js("document.querySelector('#summary').innerText.includes('PASSED')")
    # a 3-D view is WebGL, the rest SVG; zooming works (the x range follows a relayout)
    assert browser.js("!!document.querySelector('#fig-short_fault-view3d canvas')")
    rng = browser.js("""(async () => { const el = document.getElementById('fig-short_fault-diff');
        await Plotly.relayout(el, {'xaxis.range': [6, 7]}); return el._fullLayout.xaxis4.range; })()""")
    assert rng == [6, 7], "the shared time axis of the difference plot zooms all panels"
    assert browser.problems() == []


def test_report_columns_take_extra_result_fields():
    from hil.report import html_page
    r = {"name": "a", "status": "passed", "board": "hardware", "link": "serial", "duration_s": 1.0, "criteria": []}
    plain = html_page("s", [r], {"git": "x"})
    assert "<th>where</th>" not in plain
    placed = html_page("s", [dict(r, where="bench-3/place-7")], {"git": "x"})
    assert "<th>where</th>" in placed and "<td>bench-3/place-7</td>" in placed and "where bench-3/place-7" in placed


# ------------------------------------------------------------------------------------------------ nav --plot

def test_nav_plot_writes_height_velocity_3d_and_fault_timeline(tmp_path):
    from bench import recording, synth
    rec = synth.walk(path="straight", seed=4, errors="residual", rate_hz=200.0,
                     faults=[{"sensor": 1, "kind": "bias_jump", "channel": "gyro", "start_s": 7.0,
                              "value": [0.5, 0.0, 0.0]}])
    recording.save(rec, tmp_path / "w.rec")
    out = tmp_path / "plots"
    p = subprocess.run([*PYRANAV, "nav", str(tmp_path / "w.rec"), "--plot", str(out), "--quiet"], cwd=REPO,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    names = {"top_view", "view_3d", "height_velocity", "error_along_path", "stance_timeline", "faults"}
    assert {q.stem for q in out.glob("*.png")} == names
    assert all(png_size(q)[0] >= 1000 for q in out.glob("*.png"))
    specs = json.loads((out / "figures.json").read_text())
    hv = specs["height_velocity"]["plotly"]
    assert [d["name"] for d in hv["data"]] == ["truth", "reference"] * 3
    assert [hv["layout"][k]["title"]["text"] for k in ("yaxis", "yaxis2", "yaxis3")] == [
        "height z (m)", "horizontal speed (m/s)", "vertical velocity (m/s)"]
    fl = specs["faults"]["plotly"]["layout"]
    ticks = dict(zip(fl["yaxis"]["ticktext"], fl["yaxis"]["tickvals"]))
    y = ticks["sensor 1 injected"]
    inj = [s for s in fl["shapes"] if s["type"] == "rect" and s["y0"] <= y + 0.4 and s["y1"] >= y - 0.4]
    assert len(inj) == 1 and inj[0]["x0"] == pytest.approx(7.0, abs=0.005)
    assert inj[0]["fillcolor"] == "#D55E00"          # the gyro channel's colour
    page = (out / "index.html").read_text()   # drawn like the HIL page (same bench.figures code, checked there)
    assert page.count("class='pn-plot'") == len(names) and page.count("<script>") == 2


# ------------------------------------------------------------------------------------------------ calibration

class _Tables(HTMLParser):
    """Rows of every <table> of a page, cell text only."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: dict[str, list[list[str]]] = {}
        self._t = None
        self._row = None
        self._cell = None
        self.n = 0

    def handle_starttag(self, tag, attrs):
        if tag == "table":
            self.n += 1
            self._t = self.tables.setdefault(dict(attrs).get("id") or f"t{self.n}", [])
        elif tag == "tr" and self._t is not None:
            self._row = []
            self._t.append(self._row)
        elif tag in ("td", "th") and self._row is not None:
            self._cell = []
        elif tag == "br" and self._cell is not None:
            self._cell.append("\n")

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self._row.append("".join(self._cell).strip())
            self._cell = None
        elif tag == "table":
            self._t = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


@pytest.fixture(scope="module")
def cal_report(tmp_path_factory):
    from bench.synth.calibration import calibration_session
    from calibration import calfile
    from calibration.report import write_report
    from calibration.session import SolveOptions, solve
    rec = calibration_session(12, seed=61, unit_seed=62, rate_hz=200)
    doc = calfile.build_document(solve(rec, SolveOptions()))
    out = tmp_path_factory.mktemp("cal")
    write_report(doc, out)
    parser = _Tables()
    parser.feed((out / "index.html").read_text())
    return doc, out, parser.tables


def test_calibration_report_is_in_mg_ppm_and_mrad(cal_report):
    doc, out, tables = cal_report
    accel = next(t for t in tables.values() if t[0][:4] == ["sensor", "bias (mg)", "scale error (ppm of declared)",
                                                            "non-orthogonality (mrad)"])
    gyro = next(t for t in tables.values() if t[0][:2] == ["sensor", "bias (deg/s)"])
    assert "scale error (ppm of declared)" in gyro[0] and "misalignment (mrad)" in gyro[0]
    page = (out / "index.html").read_text()
    assert "(m/s^2)/count)" not in "".join(" ".join(r) for r in accel)
    for row, s in zip(accel[1:], doc["sensors"]):
        a = s["accel"]
        cps = s["scales_declared"]["accel_counts_per_mps2"]
        bias_mg = [x / 9.80665 * 1e3 for x in a["bias"]["value_si"]]
        ppm = [(k * cps - 1.0) * 1e6 for k in a["scale"]["value"]]
        mrad = [t * 1e3 for t in a["misalignment"]["value"]]
        assert [float(x.split(": ")[1].split(" ")[0]) for x in row[1].split("\n")] == pytest.approx(bias_mg,
                                                                                                     rel=1e-3)
        assert [float(x.split(": ")[1].split(" ")[0]) for x in row[2].split("\n")] == pytest.approx(ppm, rel=1e-3)
        assert [float(x.split(": ")[1].split(" ")[0]) for x in row[3].split("\n")] == pytest.approx(mrad, rel=1e-3)
        assert all(abs(b) < 200 for b in bias_mg) and all(abs(p) < 5e4 for p in ppm)   # MPU9250-sized numbers
    assert len(gyro) == 1 + len(doc["sensors"]) and "Gyroscope parameters" in page


def test_calibration_noise_table_reads_the_generator_noise(cal_report):
    doc, _, tables = cal_report
    rows = tables["noise"]
    assert rows[0][:7] == ["sensor", "channel", "axis", "N", "B", "tau_B (s)", "K"]
    body = rows[1:]
    assert len(body) == len(doc["sensors"]) * 2 * 3
    assert {(r[0], r[1], r[2]) for r in body} == {(s["id"], c, a) for s in doc["sensors"] for c in ("accel", "gyro")
                                                  for a in "xyz"}
    # the generator: 300 ug/sqrt(Hz) and 0.01 deg/s/sqrt(Hz) over fs/2, so Allan N = n / sqrt(2)
    # (tests/test_calibration_file.py); in the table's units ug/sqrt(Hz) and deg/sqrt(h)
    acc_n = [float(r[3]) for r in body if r[1] == "accel"]
    gyr_n = [float(r[3]) for r in body if r[1] == "gyro"]
    np.testing.assert_allclose(acc_n, 300.0 / np.sqrt(2), rtol=0.2)
    np.testing.assert_allclose(gyr_n, 0.01 / np.sqrt(2) * 60.0, rtol=0.2)
    assert all(r[7] == "ug/sqrt(Hz), ug, ug/sqrt(s)" for r in body if r[1] == "accel")
    assert all(float(r[4]) > 0 for r in body)


def test_calibration_figures_distinct_curves_wide_pngs_and_render(cal_report, browser):
    doc, out, _ = cal_report
    specs = json.loads((out / "figures.json").read_text())
    allan = specs["Allan deviation"]["plotly"]["data"]
    for axis in ("y", "y2"):
        curves = [d for d in allan if d["yaxis"] == axis and d.get("name")]
        assert len(curves) == 12
        assert len({(d["line"]["color"], d["line"]["dash"]) for d in curves}) == 12, "12 distinct curves"
    pngs = {p.stem: png_size(p) for p in out.glob("*.png")}
    assert {"residuals", "accel_params", "gyro_params", "turns", "coverage", "allan"} <= set(pngs)
    assert all(w >= 1000 for w, _ in pngs.values()), pngs
    check_page(browser, out / "index.html", len(specs))
