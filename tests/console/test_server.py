"""The console's HTTP refusals, rate limits and audit log, against a real server on loopback."""

from __future__ import annotations

import time

import pytest



def test_page_and_assets_are_served_with_a_strict_policy(console_env):
    server, client = console_env.server, console_env.client
    resp, body = client.request("GET", "/")
    assert resp.status == 200 and b"coldpick console" in body
    assert "script-src 'self'" in resp.getheader("Content-Security-Policy")
    assert resp.getheader("X-Frame-Options") == "DENY"
    for name in ("console.js", "console.css"):
        resp, body = client.request("GET", f"/static/{name}")
        assert resp.status == 200 and len(body) > 100
    resp, _ = client.request("GET", "/static/../server.py")
    assert resp.status == 404


def test_nothing_but_the_login_without_a_session(console_env):
    server, loop, client = console_env.server, console_env.loop, console_env.client
    for path in ("/api/state", "/api/frame?after=-1", "/api/time"):
        status, body, _ = client.json("GET", path)
        assert status == 401, path
    status, body, _ = client.json("GET", "/api/session")
    assert status == 200 and body == {"authenticated": False}


def test_control_without_authentication_is_refused_and_changes_nothing(console_env):
    server, loop, client = console_env.server, console_env.loop, console_env.client
    for cmd in ({"action": "mode", "mode": "manual"}, {"action": "estop"}, {"action": "system", "on": False}):
        status, body, _ = client.command(cmd, csrf="guessed-token")
        assert status == 401, cmd
    forged = console_env.new_client()
    forged.cookie = "coldpick_session=not-a-real-session"
    status, _, _ = forged.command({"action": "jog", "axis": "x", "step_m": 0.01}, csrf="x")
    assert status == 401
    time.sleep(0.1)
    assert loop.ran == [] and loop.mode == "auto" and server.bridge.pending_count() == 0
    refused = [e for e in console_env.audit() if e["action"] == "command"]
    assert len(refused) == 4 and all(e["result"] == "refused" and e["user"] is None for e in refused)


def test_wrong_password_and_unknown_user_are_refused(console_env):
    server, client = console_env.server, console_env.client
    assert client.login(console_env.user, "wrong")[0] == 401
    assert client.login("mallory", console_env.password)[0] == 401
    assert client.cookie is None
    assert [e["result"] for e in console_env.audit() if e["action"] == "login"] == ["refused", "refused"]


def test_login_sets_a_strict_httponly_cookie(console_env):
    client = console_env.client
    status, body, resp = client.login()
    assert status == 200 and body["user"] == console_env.user and len(body["csrf"]) >= 32
    cookie = resp.getheader("Set-Cookie")
    assert "HttpOnly" in cookie and "SameSite=Strict" in cookie and "Path=/" in cookie
    status, body, _ = client.json("GET", "/api/session")
    assert body == {"authenticated": True, "user": console_env.user, "csrf": client.csrf}


def test_missing_or_wrong_csrf_is_refused_and_changes_nothing(console_env):
    server, loop, client = console_env.server, console_env.loop, console_env.client
    client.login()
    other = console_env.new_client()
    other.login()
    for csrf in (None, "", "wrong" * 8, other.csrf):
        status, body, _ = client.command({"action": "mode", "mode": "manual"}, csrf=csrf)
        assert status == 403 and "CSRF" in body["error"], csrf
    status, _, _ = client.json("POST", "/api/logout", {}, {})
    assert status == 403
    time.sleep(0.1)
    assert loop.ran == [] and loop.mode == "auto"
    assert client.json("GET", "/api/session")[1]["authenticated"] is True  # logout without CSRF did nothing
    refusals = [e for e in console_env.audit() if e["result"] == "refused" and e["user"] == console_env.user]
    assert len(refusals) == 5 and all("CSRF" in e["message"] for e in refusals)


def test_cross_origin_and_non_json_posts_are_refused(console_env):
    server, loop, client = console_env.server, console_env.loop, console_env.client
    client.login()
    status, _, _ = client.json("POST", "/api/command", {"action": "estop"},
                               {"X-CSRF-Token": client.csrf, "Origin": "https://evil.example"})
    assert status == 403
    resp, _ = client.request("POST", "/api/command", raw=b"action=estop",
                             headers={"X-CSRF-Token": client.csrf, "Content-Type": "application/x-www-form-urlencoded"})
    assert resp.status == 415
    time.sleep(0.1)
    assert loop.ran == []


def test_a_valid_command_reaches_the_loop_and_is_audited(console_env):
    server, loop, client = console_env.server, console_env.loop, console_env.client
    client.login()
    status, body, _ = client.command({"action": "mode", "mode": "manual"})
    assert status == 200 and body["ok"] and body["message"] == "mode done"
    assert [c.action for c in loop.ran] == ["mode"] and loop.ran[0].user == console_env.user
    entry = console_env.audit()[-1]
    assert entry["user"] == console_env.user and entry["action"] == "mode" and entry["args"] == {"mode": "manual"}
    assert entry["result"] == "ok" and entry["client"] == "127.0.0.1" and entry["time_utc"].endswith("+00:00")


def test_bad_commands_are_refused_with_the_field_named(console_env):
    server, loop, client = console_env.server, console_env.loop, console_env.client
    client.login()
    for cmd, word in (({"action": "fly"}, "action"), ({"action": "jog", "axis": "w", "step_m": 0.01}, "axis"),
                      ({"action": "jog", "axis": "x", "step_m": 5.0}, "step_m"),
                      ({"action": "suction", "on": "yes"}, "on"),
                      ({"action": "goto", "seq": 10**9, "u": 0.5, "v": 0.5}, "too old")):
        status, body, _ = client.command(cmd)
        assert status == 400 and word in body["error"], (cmd, body)
    assert loop.ran == []
    assert [e["result"] for e in console_env.audit()[-5:]] == ["bad_request"] * 5


def test_click_resolves_to_the_carton_the_operator_saw(console_env):
    server, loop, client = console_env.server, console_env.loop, console_env.client
    client.login()
    seq = server.bridge.latest().seq
    status, body, _ = client.command({"action": "goto", "seq": seq, "u": 200 / 1280, "v": 180 / 720})
    assert status == 200, body
    assert body["args"]["det"] == 0 and body["args"]["xyz_world_m"] == [1.0, 2.0, 1.5]
    status, body, _ = client.command({"action": "goto", "seq": seq, "u": 0.9, "v": 0.9})
    assert status == 400 and "no carton" in body["error"]


def test_control_is_rate_limited_per_user_but_stop_always_passes(console_env):
    server, loop, client = console_env.server, console_env.loop, console_env.client
    client.login()
    codes = [client.command({"action": "mode", "mode": "manual"})[0] for _ in range(8)]
    assert codes[:4] == [200] * 4 and 429 in codes[4:]
    for _ in range(5):
        assert client.command({"action": "stop"})[0] == 200
    assert any(e["result"] == "rate_limited" for e in console_env.audit())
    time.sleep(0.6)  # 2 per second refill
    assert client.command({"action": "mode", "mode": "auto"})[0] == 200


def test_login_attempts_are_rate_limited_per_address(console_env):
    server, client = console_env.server, console_env.client
    codes = [client.login(console_env.user, "guess")[0] for _ in range(7)]
    assert codes[:5] == [401] * 5 and codes[5:] == [429, 429]
    assert client.login()[0] == 429  # even the right password waits: no guessing oracle


def test_state_reports_the_snapshot(console_env):
    server, client = console_env.server, console_env.client
    client.login()
    status, s, _ = client.json("GET", "/api/state")
    assert status == 200 and s["user"] == console_env.user and s["mode"] == "auto"
    assert s["detections"] == [{"det": 0, "xyxy_px": [100.0, 100.0, 300.0, 260.0], "conf": 0.9, "cls": "carton",
                                "xyz_world_m": [1.0, 2.0, 1.5]}]
    assert s["fps"] > 5 and s["stage_window_ms"]["infer"]["p50"] == 10.0


def test_link_stats_reach_the_page_as_counters_and_percentiles():
    """The link's stats object keeps up to 4096 raw RTT samples; the page gets its as_dict() summary."""
    from console.server import plain
    from firmware_protocol.link import LinkStats

    stats = LinkStats()
    stats.rtt_s.extend([0.001, 0.002, 0.003])
    shown = plain(stats)
    assert "rtt_s" not in shown and shown["rtt_samples"] == 3 and shown["rtt_p50_ms"] == pytest.approx(2.0)


def test_frames_are_jpegs_stamped_with_capture_time(console_env):
    server, client = console_env.server, console_env.client
    client.login()
    resp, body = client.request("GET", "/api/frame?after=-1")
    assert resp.status == 200 and resp.getheader("Content-Type") == "image/jpeg" and body[:2] == b"\xff\xd8"
    seq = int(resp.getheader("X-Frame-Seq"))
    t_capture, t_server = float(resp.getheader("X-Capture-T")), float(resp.getheader("X-Server-T"))
    assert 0 <= t_server - t_capture < 1.0 and resp.getheader("X-Frame-Size") == "1280x720"
    resp, _ = client.request("GET", f"/api/frame?after={seq}")
    assert resp.status == 200 and int(resp.getheader("X-Frame-Seq")) > seq


def test_logout_ends_the_session(console_env):
    server, client = console_env.server, console_env.client
    client.login()
    status, _, resp = client.json("POST", "/api/logout", {}, {"X-CSRF-Token": client.csrf})
    assert status == 200 and "Max-Age=0" in resp.getheader("Set-Cookie")
    assert client.json("GET", "/api/state")[0] == 401
    assert console_env.audit()[-1]["action"] == "logout"


def test_refused_requests_leave_the_real_controller_untouched(real_loop_console):
    """Against the real loop and the emulator over a pty: without a session, or without the CSRF token,
    nothing reaches the controller (the emulator's execution log) and the loop's mode and switch stay."""
    env = real_loop_console
    emulator = env.link.emulator
    client = env.client
    client.login()
    assert client.command({"action": "mode", "mode": "manual"})[0] == 200  # the loop stops picking on its own
    assert client.command({"action": "home"})[0] == 200  # home is the top of Z: a known place to start from
    deadline = time.monotonic() + 20
    while (st := env.link.get_status()).moving or st.state == "HOMING" or not st.homed:
        assert time.monotonic() < deadline, "the gantry never came to rest at home"
        time.sleep(0.05)

    def controller_state():
        changes = [e for e in emulator.log_entries("exec") if e.name in STATE_CHANGING]
        return len(changes), emulator.position_world_m(), env.link.get_status().state, env.control.mode, \
            env.control.system_on

    before = controller_state()
    anonymous = env.new_client()
    attempts = ({"action": "estop"}, {"action": "mode", "mode": "auto"}, {"action": "system", "on": False},
                {"action": "jog", "axis": "x", "step_m": 0.05}, {"action": "home"}, {"action": "suction", "on": True})
    for cmd in attempts:
        assert anonymous.command(cmd, csrf="x")[0] == 401
        assert client.command(cmd, csrf=None)[0] == 403
        assert client.command(cmd, csrf="forged-token")[0] == 403
    time.sleep(0.3)
    assert controller_state() == before
    # ...while with the token a command does reach the loop, and its checks: z is at the top of the envelope
    status, body, _ = client.command({"action": "jog", "axis": "z", "step_m": 0.1})
    assert status == 409 and "outside the envelope" in body["message"], body
    assert controller_state() == before


STATE_CHANGING = {"ESTOP", "STOP", "MOVE_TO", "HOME", "SUCTION", "RESET"}
