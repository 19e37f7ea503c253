"""Parameters: declarations, validation, byte-wise INT32 encoding, files (autopilot.params)."""

import math
import struct

import pytest

from autopilot import params as P
from autopilot.control import gains
from quadsil_common.mav import mavlink


@pytest.fixture
def store():
    return P.ParamStore(P.default_table())


def test_every_declaration_is_valid_and_unique():
    table = P.default_table()
    names = [d.name for d in table.decls]
    assert len(names) == len(set(names))
    for d in table.decls:
        d.check()  # raises on a bad declaration
        assert len(d.name) <= 16 and d.name.isascii() and d.name == d.name.upper()
        assert d.ptype in (mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_REAL32)
        assert d.meaning
    assert names == sorted(names), "invariant order (alphabetical) gives stable indices"
    assert [table.index[n] for n in names] == list(range(len(names)))


def test_table_holds_the_gains_and_the_px4_names():
    table = P.default_table()
    for gp in gains.PARAMS:  # declared once, in gains.py
        d = table.decl(gp.name)
        start = gains.preset_values("default", "adaptive")[gp.name]  # the tuned preset of the default CTRL_TYPE
        assert (d.default, d.min, d.max, d.unit) == (start, gp.min, gp.max, gp.unit)
        assert d.ptype == (P.INT32 if gp.is_int else P.REAL32)
    for name in (
        "MIS_TAKEOFF_ALT",
        "NAV_ACC_RAD",
        "MPC_XY_CRUISE",
        "MPC_TKO_SPEED",
        "MPC_LAND_SPEED",
        "RTL_RETURN_ALT",
        "COM_DISARM_LAND",
        "COM_DL_LOSS_T",
        "NAV_DLL_ACT",
        "MAV_SYS_ID",
        "SYS_AUTOSTART",
        "CTRL_TYPE",
        "CTRL_PRESET",
        "BAT_LOW_THR",
        "BAT1_CAPACITY",
    ):
        assert name in table
    assert table.decl("MAV_SYS_ID").read_only
    assert table.decl("NAV_DLL_ACT").default == 0, "GCS loss failsafe disabled by default, like PX4"


def test_bad_declarations_are_refused():
    with pytest.raises(ValueError):
        P.ParamDecl("A_NAME_LONGER_THAN_16", P.REAL32, 1, 0, 2, "", "x").check()
    with pytest.raises(ValueError):
        P.ParamDecl("X", P.REAL32, 3, 0, 2, "", "x").check()  # default out of range
    with pytest.raises(ValueError):
        P.ParamDecl("X", P.INT32, 0.5, 0, 2, "", "x").check()
    with pytest.raises(ValueError):
        P.ParamTable([P.ParamDecl("X", P.REAL32, 1, 0, 2, "", "x")] * 2)


@pytest.mark.parametrize("value", [0, 1, 2, 7, -1, -2, 10015, 2**31 - 1, -(2**31)])
def test_int32_travels_bytewise(value):
    wire = P.encode_value(P.INT32, value)
    assert struct.pack("<f", wire) == struct.pack("<i", value)  # the int's own four bytes (PX4, QGC, MAVSDK)
    assert P.decode_value(P.INT32, wire) == value


def test_real32_is_rounded_to_float32():
    assert P.encode_value(P.REAL32, 0.1) == struct.unpack("<f", struct.pack("<f", 0.1))[0]
    assert P.decode_value(P.REAL32, 2.5) == 2.5


def test_set_validates_range_type_and_read_only(store):
    ok = store.set("MIS_TAKEOFF_ALT", 5.0, P.REAL32)
    assert ok.ok and store["MIS_TAKEOFF_ALT"] == 5.0
    bad = store.set("MIS_TAKEOFF_ALT", 1000.0, P.REAL32)
    assert not bad.ok and bad.value == 5.0 and bad.error == mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
    assert "out of range" in bad.reason
    wrong = store.set("NAV_DLL_ACT", 2.0, P.REAL32)
    assert not wrong.ok and "wrong type" in wrong.reason and store["NAV_DLL_ACT"] == 0
    frac = store.set("NAV_DLL_ACT", 1.5, P.INT32)
    assert not frac.ok
    ro = store.set("MAV_SYS_ID", 7, P.INT32)
    assert not ro.ok and ro.error == mavlink.MAV_PARAM_ERROR_READ_ONLY
    unknown = store.set("NO_SUCH_PARAM", 1.0)
    assert not unknown.ok and unknown.error == mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST
    assert not store.set("MIS_TAKEOFF_ALT", math.nan).ok


def test_float32_rounded_bounds_stay_settable(store):
    lo = struct.unpack("<f", struct.pack("<f", 0.05))[0]  # what a GCS sends for the bound 0.05
    assert store.set("NAV_ACC_RAD", lo, P.REAL32).ok


def test_guards_and_listeners(store):
    seen = []
    store.listeners.append(lambda n, v: seen.append((n, v)))
    store.guards.append(lambda n, old, new: "not now" if n == "CTRL_TYPE" else None)
    assert not store.set("CTRL_TYPE", 1, P.INT32).ok
    store.set("MPC_XY_CRUISE", 1.0)
    store.set("MPC_XY_CRUISE", 1.0)  # unchanged: no second notification
    assert seen == [("MPC_XY_CRUISE", 1.0)]


def test_save_load_round_trip(store, tmp_path):
    store.set("MPC_XY_CRUISE", 1.25)
    store.set("NAV_DLL_ACT", 2, P.INT32)
    store.set("SMC_K_XY", 3.5)
    path = tmp_path / "ap.params"
    store.save(path)
    fresh = P.ParamStore(P.default_table())
    assert fresh.load(path) == []
    assert fresh.as_dict() == store.as_dict()


def test_load_reports_bad_lines_and_applies_the_good_ones(store, tmp_path):
    path = tmp_path / "bad.params"
    path.write_text(
        "# a comment\n"
        "MPC_XY_CRUISE 2.0\n"
        "NO_SUCH_PARAM 1\n"
        "MIS_TAKEOFF_ALT banana\n"
        "NAV_ACC_RAD 1e9\n"
        "just_one_field\n"
        "1\t1\tRTL_RETURN_ALT\t15.0\t9\n"
    )  # a QGC .params line
    problems = store.load(path)
    assert store["MPC_XY_CRUISE"] == 2.0 and store["RTL_RETURN_ALT"] == 15.0
    assert len(problems) == 4
    assert any(":3:" in p and "unknown parameter" in p for p in problems)
    assert any(":4:" in p and "not a number" in p for p in problems)
    assert any(":5:" in p and "out of range" in p for p in problems)
    assert any(":6:" in p for p in problems)


def test_apply_first_names_load_before_the_rest(store, tmp_path):
    order = []
    store.listeners.append(lambda n, v: order.append(n))
    store.apply_first = ("CTRL_TYPE",)
    (tmp_path / "f.params").write_text("BS_K1_RP 7.0\nCTRL_TYPE 2\n")
    store.load(tmp_path / "f.params")
    assert order == ["CTRL_TYPE", "BS_K1_RP"]


def test_param_id_strings():
    assert P.param_id_str(b"MIS_TAKEOFF_ALT\x00") == "MIS_TAKEOFF_ALT"
    assert P.param_id_str("ABCDEFGHIJKLMNOP") == "ABCDEFGHIJKLMNOP"  # exactly 16: no NUL on the wire


# --- the exact answer to each refusal (the reason is the STATUSTEXT a GCS shows, the error its PARAM_ERROR) -----

E = mavlink


@pytest.mark.parametrize("name, value, ptype, error, reason", [
    ("NO_SUCH_PARAM", 1.0, None, E.MAV_PARAM_ERROR_DOES_NOT_EXIST, "unknown parameter NO_SUCH_PARAM"),
    ("NAV_DLL_ACT", 2.0, P.REAL32, E.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, f"NAV_DLL_ACT: wrong type {P.REAL32}, "
                                                                        "expected INT32"),
    ("MIS_TAKEOFF_ALT", 5.0, P.INT32, E.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, f"MIS_TAKEOFF_ALT: wrong type "
                                                                           f"{P.INT32}, expected REAL32"),
    ("MAV_SYS_ID", 7.0, P.INT32, E.MAV_PARAM_ERROR_READ_ONLY, "MAV_SYS_ID is read-only"),
    ("MIS_TAKEOFF_ALT", math.inf, None, E.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, "MIS_TAKEOFF_ALT: value not finite"),
    ("NAV_DLL_ACT", 1.5, P.INT32, E.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, "NAV_DLL_ACT: not an integer"),
    ("MIS_TAKEOFF_ALT", 100.5, None, E.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
     "MIS_TAKEOFF_ALT=100.5 out of range [0.5, 100]"),
    ("MIS_TAKEOFF_ALT", 0.25, None, E.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
     "MIS_TAKEOFF_ALT=0.25 out of range [0.5, 100]"),
    ("NAV_DLL_ACT", 4.0, P.INT32, E.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
     "NAV_DLL_ACT=4 not accepted (one of 0, 1, 2, 3, 5, 6)"),  # in range, but no PX4 action (docs/failsafes.md)
])
def test_refusals_answer_with_their_error_and_reason(store, name, value, ptype, error, reason):
    before = store.as_dict()
    res = store.set(name, value, ptype)
    assert (res.ok, res.error, res.reason) == (False, error, reason)
    assert store.as_dict() == before, "a refused value is never stored"
    if name in store.table:
        assert res.value == before[name], "the answer carries the value kept"


@pytest.mark.parametrize("name, value", [("MIS_TAKEOFF_ALT", 0.5), ("MIS_TAKEOFF_ALT", 100.0), ("NAV_DLL_ACT", 6.0),
                                         ("NAV_DLL_ACT", 0.0), ("COM_DISARM_LAND", -1.0)])
def test_each_bound_itself_is_accepted(store, name, value):
    res = store.set(name, value)
    assert res == (True, value, E.MAV_PARAM_ERROR_NO_ERROR, "") and store[name] == value


def test_a_guard_refusal_is_permission_denied_with_the_guards_words(store):
    store.guards.append(lambda n, old, new: f"{n} cannot change from {old:g} to {new:g} in flight")
    res = store.set("CTRL_TYPE", 1, P.INT32)
    assert res == (False, store["CTRL_TYPE"], E.MAV_PARAM_ERROR_PERMISSION_DENIED,
                   f"CTRL_TYPE cannot change from {store['CTRL_TYPE']:g} to 1 in flight")


def test_forced_set_skips_the_checks_but_keeps_the_type(store):
    res = store.set("NAV_DLL_ACT", 4.7, force=True)  # internal use: no range or enumeration check
    assert res == (True, 4.0, E.MAV_PARAM_ERROR_NO_ERROR, "") and store["NAV_DLL_ACT"] == 4.0
    assert store.set("MIS_TAKEOFF_ALT", 0.1, force=True).value == struct.unpack("<f", struct.pack("<f", 0.1))[0]


def test_load_problems_name_file_line_and_reason(store, tmp_path):
    path = tmp_path / "p.params"
    path.write_text("NO_SUCH_PARAM 1\nMAV_SYS_ID 9\nMAV_SYS_ID 1\nMIS_TAKEOFF_ALT x\na b c\nNAV_DLL_ACT 4\n")
    assert store.load(path) == [
        f"{path}:1: unknown parameter 'NO_SUCH_PARAM'",
        f"{path}:2: MAV_SYS_ID is read-only, kept 1",  # the same value (line 3) is no problem
        f"{path}:4: MIS_TAKEOFF_ALT: value 'x' is not a number",
        f"{path}:5: expected 'NAME value', got 'a b c'",
        f"{path}:6: NAV_DLL_ACT=4 not accepted (one of 0, 1, 2, 3, 5, 6)",
    ]


def test_a_long_bad_line_is_quoted_to_80_characters():
    line = "X" * 50 + " " + "Y" * 50 + " Z"
    ((_, name, _, err),) = P.parse_param_text(line)
    assert name == "" and err == f"expected 'NAME value', got {line[:80]!r}"
