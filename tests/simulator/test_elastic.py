"""The wing signals carry the elastic modes, and the modes matter to the rigid body."""
import numpy as np
from scipy import signal

from flexid.simulator.sensors import ideal_channels
from flexid.simulator.trim import linear_modes, solve_trim


FS = 100.0
WELCH_BIN_HZ = FS / 1024  # the spectra's frequency resolution (nperseg 1024)


def rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


def _psd(x, fs=FS):
    return signal.welch(x - np.mean(x), fs=fs, nperseg=1024)


def _peak_hz(x, low, high, fs=FS):
    f, p = _psd(x, fs)
    band = (f > low) & (f < high)
    return f[band][np.argmax(p[band])]


def _aeroelastic(nominal, airspeed):
    trim = solve_trim(airspeed, 150.0, nominal.params, nominal.structure)
    return linear_modes(trim, nominal.params, nominal.structure)


def test_wing_accelerometer_spectra_peak_at_the_modes(nominal, turbulent_pair):
    sorties, _, _ = turbulent_pair
    frame, rigid = sorties[0].frame, sorties[1].frame
    modes = _aeroelastic(nominal, 22.0)
    f_sym = modes["symmetric_bending"].frequency_hz
    f_anti = modes["antisymmetric_bending"].frequency_hz
    f_inplane = modes["in_plane"].frequency_hz
    # Above the rigid-body band (> 2.5 Hz) the tips' vertical accelerations peak at first
    # bending and the tips' lateral accelerations at the in-plane mode. Damped peaks sit a
    # little off the undamped frequency of these strongly aero-damped modes, hence the
    # tolerance. The antisymmetric tip motion (a09z − a19z) is dominated by rigid roll, whose
    # spectrum falls through the mode; what flexibility adds to it, the ratio to the rigid
    # aircraft flown through the same gusts, peaks at antisymmetric bending.
    for name in ("a09z_mps2", "a19z_mps2"):
        assert abs(_peak_hz(frame[name].to_numpy(), 2.5, 30.0) / f_sym - 1) < 0.25, name
    f, p_flex = _psd(frame["a09z_mps2"].to_numpy() - frame["a19z_mps2"].to_numpy())
    _, p_rigid = _psd(rigid["a09z_mps2"].to_numpy() - rigid["a19z_mps2"].to_numpy())
    band = (f > 5.0) & (f < 15.0)
    ratio = signal.savgol_filter(p_flex[band] / p_rigid[band], 9, 2)
    assert abs(f[band][np.argmax(ratio)] / f_anti - 1) < 0.2
    # The in-plane mode is lightly damped: its peak is sharp, and the tips' lateral spectra must
    # put it inside the mode's half-power band, ±ζ·f_n (the displacement-to-acceleration shift of
    # the peak, f_n(1/sqrt(1 - 2ζ²) - 1), is under 0.01 Hz here), widened by half a Welch bin.
    # A spectrum estimate errs by a factor 2 (needed to move the argmax outside that band) only
    # at > 4 sd with the ~46 Welch averages of 240 s.
    inplane = modes["in_plane"]
    for name in ("a09y_mps2", "a19y_mps2"):
        tolerance_hz = inplane.damping_ratio * f_inplane + WELCH_BIN_HZ / 2
        assert abs(_peak_hz(frame[name].to_numpy(), 2.5, 30.0) - f_inplane) < tolerance_hz, name


def test_strain_responds_to_gusts_at_the_modes(nominal, turbulent_flight):
    """Gust → strain frequency response (noise-free channels): root bending strain peaks at the
    (damped) first bending mode, the 45° rosette element at torsion."""
    _, record, prepared = turbulent_flight
    ideal = ideal_channels(record, prepared.structure)
    gust_alpha = record[:, -4] / ideal["airspeed_mps"]  # w gust / V
    modes = _aeroelastic(nominal, 22.0)

    def response_peak(name, low, high):
        f, pxy = signal.csd(gust_alpha, ideal[name], fs=FS, nperseg=1024)
        _, pxx = signal.welch(gust_alpha, fs=FS, nperseg=1024)
        band = (f > low) & (f < high)
        return f[band][np.argmax(np.abs(pxy[band] / pxx[band]))]

    f_sym = modes["symmetric_bending"]
    damped = f_sym.frequency_hz * np.sqrt(max(1 - 2 * f_sym.damping_ratio**2, 0.1))  # response peak
    assert abs(response_peak("eps1y_ue", 2.5, 30.0) / damped - 1) < 0.15
    # torsion (ζ ≈ 0.08): the strain's response peak, f_n·sqrt(1 - 2ζ²), within the mode's
    # half-power band ±ζ·f_n plus half a Welch bin, as for the in-plane mode above
    torsion = modes["torsion"]
    torsion_peak = torsion.frequency_hz * np.sqrt(1 - 2 * torsion.damping_ratio**2)
    tolerance_hz = torsion.damping_ratio * torsion.frequency_hz + WELCH_BIN_HZ / 2
    assert abs(response_peak("eps1z_ue", 12.0, 30.0) - torsion_peak) < tolerance_hz


def test_measured_strain_spectrum_above_noise_floor(turbulent_flight):
    sortie, _, _ = turbulent_flight
    f, p = signal.welch(sortie.frame["eps1y_ue"].to_numpy(), fs=FS, nperseg=1024)
    floor = sortie.metadata["noise_sigma"]["eps1y_ue"] ** 2 / (FS / 2)
    assert np.all(p[(f > 0.2) & (f < 5.0)] > 3 * floor)  # bending content, not sensor noise


def test_frozen_modes_centre_accelerometer_agrees_with_imu(doublet_pair):
    """Rigid aircraft: the IMU and accelerometer 10 differ only by their few-cm lever arm."""
    _, records, prepared = doublet_pair
    ideal = ideal_channels(records[1], prepared[1].structure)
    for axis in "xyz":
        imu, centre = ideal[f"a{axis}_mps2"], ideal[f"a10{axis}_mps2"]
        assert rms(imu - centre) < 0.05, axis
    assert np.corrcoef(ideal["az_mps2"], ideal["a10z_mps2"])[0, 1] > 0.999


def test_flexibility_changes_the_rigid_body_response(doublet_pair, turbulent_pair):
    """Same inputs, flexible vs rigid. The elastic twist and the modal aerodynamics move the
    rigid-body states by a few percent after a doublet (noise-free states, so a few percent is
    far above numerical noise); what the IMU measures in turbulence differs by tens of percent,
    since the fuselage rides on the modes."""
    _, records, _ = doublet_pair
    for column, name in ((4, "q"), (7, "theta"), (11, "altitude")):
        a = records[0][:, column] - records[0][0, column]
        b = records[1][:, column] - records[1][0, column]
        assert rms(a - b) > 0.02 * rms(b), name
    sorties, _, _ = turbulent_pair
    flexible, rigid = sorties[0].frame, sorties[1].frame
    az_f, az_r = flexible["az_mps2"].to_numpy(), rigid["az_mps2"].to_numpy()
    assert rms(az_f - az_r) > 0.15 * rms(az_r - az_r.mean())
    # and the rigid aircraft's wing signals carry no strain beyond the sensor noise
    assert np.all(np.abs(rigid["eps1y_ue"]) < 20.0)
