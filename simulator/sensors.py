"""Sensor models of the simulator: IMU, magnetometer, barometer (HIL_SENSOR) and GPS (HIL_GPS).

Pure models: ground truth in, noisy measurements out. Every random draw comes from the one
``numpy.random.Generator`` given to :class:`SensorModel` (the simulator derives it from the scenario seed,
apart from the disturbance generator, see :func:`sensor_rng`); the ground truth is never modified.

Noise levels follow PX4 SITL's Gazebo plugins (``iris.sdf`` IMU, ``gazebo_barometer_plugin``,
``gazebo_magnetometer_plugin``, ``gazebo_gps_plugin``), see :class:`SensorNoise`:

=============  ==========================================================  ==============================
sensor         model                                                       default
=============  ==========================================================  ==============================
accelerometer  f_frd + b_a + n,  n ~ N(0, (ρ_a²/Δt)),  ḃ_a Gauss-Markov    ρ_a = 1.86e-3 m/s²/√Hz
                                                                           (σ ≈ 0.029 m/s² at 250 Hz),
                                                                           walk 6e-3 m/s³/√Hz, τ = 300 s
gyroscope      Ω_frd + b_g + n                                             ρ_g = 1.8665e-4 rad/s/√Hz
                                                                           (σ ≈ 0.003 rad/s at 250 Hz),
                                                                           walk 3.8785e-5 rad/s²/√Hz,
                                                                           τ = 1000 s
magnetometer   Rᵀ m_ned + n  (earth field, gauss)                          m_ned = (0.21, 0.015, 0.43) G
                                                                           (Zurich-like), σ = 0.005 G
barometer      ISA pressure of the AMSL altitude + n (hPa); pressure_alt   σ = 1 Pa (≈ 0.08 m)
               is the ISA altitude of the noisy pressure; temperature °C
               of the ISA at that altitude
GPS (10 Hz)    position + Gauss-Markov bias + white noise; velocity +      walk 2 (m/s)/√Hz h, 4 v, τ 60 s
               white noise (PX4's discretisation, :meth:`SensorModel.gps`) (σ ≈ 1 m h); velocity 0.2 / 0.4
               eph/epv 100/100 cm, fix 3D, 10 satellites                   (m/s)/√Hz (σ ≈ 0.06 / 0.13 m/s)
=============  ==========================================================  ==============================

The turn-on biases of PX4's IMU model (0.196 m/s², 0.0087 rad/s) exist but are off by default, so that an
estimator starts from a known state; set ``accel_turn_on_bias_m_s2`` / ``gyro_turn_on_bias_rad_s`` to use
them.

Frames: truth and measurements in NED / body FRD (contracts.md); the accelerometer measures specific force
(≈ (0, 0, −g) at rest), as HIL_SENSOR expects.
"""

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from quadsil_common.geo import Origin, ned_to_geodetic

# ISA troposphere (ICAO Doc 7488), also what PX4's baro → altitude conversion assumes.
ISA_P0_PA = 101325.0
ISA_T0_K = 288.15
ISA_LAPSE_K_M = 0.0065
ISA_EXPONENT = 5.25588  # g M / (R L)
KELVIN_0_C = 273.15

# Stream id mixed into the scenario seed: the sensor Generator is independent of the disturbance Generator.
SENSOR_STREAM_ID = 0x5E5
HIL_SENSOR_ALL_FIELDS = 0x1FFF  # acc, gyro, mag, abs/diff pressure, pressure_alt, temperature
GPS_FIX_TYPE_3D = 3
COG_UNKNOWN = 65535


def sensor_rng(seed: int) -> np.random.Generator:
    """The sensors' Generator for a scenario seed (a separate stream from the disturbances')."""
    return np.random.default_rng([int(seed), SENSOR_STREAM_ID])


def isa_pressure_pa(alt_amsl_m: float) -> float:
    """ISA static pressure (Pa) at a geometric AMSL altitude (troposphere)."""
    return ISA_P0_PA * (1.0 - ISA_LAPSE_K_M * alt_amsl_m / ISA_T0_K) ** ISA_EXPONENT


def isa_altitude_m(pressure_pa: float) -> float:
    """Inverse of :func:`isa_pressure_pa`: pressure altitude (m AMSL)."""
    return ISA_T0_K / ISA_LAPSE_K_M * (1.0 - (pressure_pa / ISA_P0_PA) ** (1.0 / ISA_EXPONENT))


def isa_temperature_c(alt_amsl_m: float) -> float:
    return ISA_T0_K - ISA_LAPSE_K_M * alt_amsl_m - KELVIN_0_C


@dataclass(frozen=True)
class SensorNoise:
    """Noise parameters (PX4 SITL Gazebo defaults); white-noise densities are scaled by 1/√Δt per sample."""

    accel_noise_density_m_s2_rthz: float = 1.86e-3
    accel_random_walk_m_s3_rthz: float = 6.0e-3
    accel_bias_tau_s: float = 300.0
    accel_turn_on_bias_m_s2: float = 0.0  # PX4: 0.196
    gyro_noise_density_rad_s_rthz: float = 1.8665e-4
    gyro_random_walk_rad_s2_rthz: float = 3.8785e-5
    gyro_bias_tau_s: float = 1000.0
    gyro_turn_on_bias_rad_s: float = 0.0  # PX4: 0.0087
    mag_sigma_gauss: float = 0.005
    baro_sigma_pa: float = 1.0
    gps_xy_random_walk_m_s_rthz: float = 2.0
    gps_z_random_walk_m_s_rthz: float = 4.0
    gps_bias_tau_s: float = 60.0
    gps_xy_noise_density_m_rthz: float = 2.0e-4
    gps_z_noise_density_m_rthz: float = 4.0e-4
    gps_vxy_noise_density_m_s_rthz: float = 0.2
    gps_vz_noise_density_m_s_rthz: float = 0.4
    gps_eph_cm: int = 100
    gps_epv_cm: int = 100
    gps_satellites: int = 10

    def __post_init__(self):
        for name, v in vars(self).items():
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
                raise ValueError(f"SensorNoise.{name} must be a finite number >= 0, got {v!r}")
        for name in ("accel_bias_tau_s", "gyro_bias_tau_s", "gps_bias_tau_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SensorNoise.{name} must be > 0")


NO_NOISE = SensorNoise(
    **{
        k: (v if k.endswith("_tau_s") or k.startswith("gps_ep") or k == "gps_satellites" else 0.0)
        for k, v in vars(SensorNoise()).items()
    }
)
"""Every noise source off (tests, ideal sensors)."""


class ImuSample(NamedTuple):
    """The HIL_SENSOR payload (field names and units of the message)."""

    xacc: float  # m/s², FRD
    yacc: float
    zacc: float
    xgyro: float  # rad/s, FRD
    ygyro: float
    zgyro: float
    xmag: float  # gauss, FRD
    ymag: float
    zmag: float
    abs_pressure: float  # hPa
    diff_pressure: float  # hPa (no airspeed sensor: 0)
    pressure_alt: float  # m AMSL
    temperature: float  # °C


class GpsSample(NamedTuple):
    """The HIL_GPS payload (field names and units of the message)."""

    fix_type: int
    lat: int  # degE7
    lon: int  # degE7
    alt: int  # mm AMSL
    eph: int  # cm
    epv: int  # cm
    vel: int  # cm/s ground speed
    vn: int  # cm/s
    ve: int
    vd: int
    cog: int  # cdeg, 0..35999, COG_UNKNOWN when not moving
    satellites_visible: int


def _i16(v: float) -> int:
    return max(-32768, min(32767, int(round(v))))


class SensorModel:
    """Noisy sensors of one vehicle; the only state is the sensor biases (and the Generator's)."""

    def __init__(
        self,
        rng: np.random.Generator,
        noise: SensorNoise = SensorNoise(),  # noqa: B008 - frozen dataclass, immutable default
        origin: Origin = Origin(),  # noqa: B008 - NamedTuple, immutable
        mag_earth_ned_gauss=(0.21, 0.015, 0.43),
    ):
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        self.rng = rng
        self.noise = noise
        self.origin = origin
        self.mag_earth_ned_gauss = tuple(float(v) for v in mag_earth_ned_gauss)
        n = noise
        self.accel_bias_m_s2 = (n.accel_turn_on_bias_m_s2 * rng.standard_normal(3)).tolist()  # FRD
        self.gyro_bias_rad_s = (n.gyro_turn_on_bias_rad_s * rng.standard_normal(3)).tolist()
        self.gps_bias_ned_m = np.zeros(3)
        xy_z = lambda xy, z: np.array([xy, xy, z])  # noqa: E731 - per-axis NED sigmas
        self._gps_walk = xy_z(n.gps_xy_random_walk_m_s_rthz, n.gps_z_random_walk_m_s_rthz)
        self._gps_pos_white = xy_z(n.gps_xy_noise_density_m_rthz, n.gps_z_noise_density_m_rthz)
        self._gps_vel_white = xy_z(n.gps_vxy_noise_density_m_s_rthz, n.gps_vz_noise_density_m_s_rthz)

    def imu(self, dt_s: float, specific_force_frd_m_s2, omega_frd_rad_s, q_wxyz, p_ned_m) -> ImuSample:
        """One HIL_SENSOR sample; ``dt_s`` is the sample period (scales white noise and bias walks)."""
        n = self.noise
        # One draw of fixed size per sample: the random stream does not depend on which noise is switched on.
        # z[0:3] accel walk, [3:6] gyro walk, [6:9] accel white, [9:12] gyro white, [12:15] mag, [15] baro.
        z = self.rng.standard_normal(16).tolist()  # scalar math below: ~3x faster than 3-vectors in numpy
        sq = math.sqrt(dt_s)
        inv_sq = 1.0 / sq
        # Gauss-Markov biases: ḃ = −b/τ + w, discretised over one sample.
        ka = 1.0 - dt_s / n.accel_bias_tau_s
        wa = n.accel_random_walk_m_s3_rthz * sq
        ba = self.accel_bias_m_s2
        ba[0] = ka * ba[0] + wa * z[0]
        ba[1] = ka * ba[1] + wa * z[1]
        ba[2] = ka * ba[2] + wa * z[2]
        kg = 1.0 - dt_s / n.gyro_bias_tau_s
        wg = n.gyro_random_walk_rad_s2_rthz * sq
        bg = self.gyro_bias_rad_s
        bg[0] = kg * bg[0] + wg * z[3]
        bg[1] = kg * bg[1] + wg * z[4]
        bg[2] = kg * bg[2] + wg * z[5]
        sa = n.accel_noise_density_m_s2_rthz * inv_sq
        sg = n.gyro_noise_density_rad_s_rthz * inv_sq
        sm = n.mag_sigma_gauss

        # Earth field into the body: Rᵀ m_ned, R(q) body FRD → NED (contracts.md).
        w, x, y, zq = q_wxyz[0], q_wxyz[1], q_wxyz[2], q_wxyz[3]
        mn, me, md = self.mag_earth_ned_gauss
        mx = (1.0 - 2.0 * (y * y + zq * zq)) * mn + 2.0 * (x * y + w * zq) * me + 2.0 * (x * zq - w * y) * md
        my = 2.0 * (x * y - w * zq) * mn + (1.0 - 2.0 * (x * x + zq * zq)) * me + 2.0 * (y * zq + w * x) * md
        mz = 2.0 * (x * zq + w * y) * mn + 2.0 * (y * zq - w * x) * me + (1.0 - 2.0 * (x * x + y * y)) * md

        alt_amsl_m = self.origin.alt_amsl_m - float(p_ned_m[2])
        p_pa = isa_pressure_pa(alt_amsl_m) + n.baro_sigma_pa * z[15]
        return ImuSample(
            xacc=float(specific_force_frd_m_s2[0]) + ba[0] + sa * z[6],
            yacc=float(specific_force_frd_m_s2[1]) + ba[1] + sa * z[7],
            zacc=float(specific_force_frd_m_s2[2]) + ba[2] + sa * z[8],
            xgyro=float(omega_frd_rad_s[0]) + bg[0] + sg * z[9],
            ygyro=float(omega_frd_rad_s[1]) + bg[1] + sg * z[10],
            zgyro=float(omega_frd_rad_s[2]) + bg[2] + sg * z[11],
            xmag=float(mx) + sm * z[12],
            ymag=float(my) + sm * z[13],
            zmag=float(mz) + sm * z[14],
            abs_pressure=p_pa * 0.01,
            diff_pressure=0.0,
            pressure_alt=isa_altitude_m(p_pa),
            temperature=isa_temperature_c(alt_amsl_m),
        )

    def gps(self, dt_s: float, p_ned_m, v_ned_m_s) -> GpsSample:
        """One HIL_GPS sample; ``dt_s`` is the GPS period.

        Discretised as PX4's ``gazebo_gps_plugin`` does: white position and velocity noise σ = density·√Δt,
        and a position bias ``b += walk·√Δt·n·Δt − b·Δt/τ``.
        """
        n = self.noise
        z = self.rng.standard_normal(9)  # [0:3] bias walk, [3:6] position white, [6:9] velocity white
        sq = math.sqrt(dt_s)
        b = self.gps_bias_ned_m
        b *= 1.0 - dt_s / n.gps_bias_tau_s
        b += self._gps_walk * (sq * dt_s) * z[0:3]
        p = np.asarray(p_ned_m, dtype=np.float64) + b + self._gps_pos_white * sq * z[3:6]
        v = np.asarray(v_ned_m_s, dtype=np.float64) + self._gps_vel_white * sq * z[6:9]
        lat_deg, lon_deg, alt_m = ned_to_geodetic(self.origin, float(p[0]), float(p[1]), float(p[2]))
        ground_speed_m_s = math.hypot(float(v[0]), float(v[1]))
        if ground_speed_m_s > 0.1:  # below that the course is noise
            cog = int(round(math.degrees(math.atan2(float(v[1]), float(v[0]))) * 100.0)) % 36000
        else:
            cog = COG_UNKNOWN
        return GpsSample(
            fix_type=GPS_FIX_TYPE_3D,
            lat=int(round(lat_deg * 1e7)),
            lon=int(round(lon_deg * 1e7)),
            alt=int(round(alt_m * 1000.0)),
            eph=int(n.gps_eph_cm),
            epv=int(n.gps_epv_cm),
            vel=min(65534, int(round(ground_speed_m_s * 100.0))),
            vn=_i16(float(v[0]) * 100.0),
            ve=_i16(float(v[1]) * 100.0),
            vd=_i16(float(v[2]) * 100.0),
            cog=cog,
            satellites_visible=int(n.gps_satellites),
        )
