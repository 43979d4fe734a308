//! The reproduction of the paper (quick fidelity): the same numbers the `reproduce` command
//! prints, asserted against eq. (11), the paper's Table 1 and the eq. (12) truth.

use northbench::reproduce::{reproduce, Fidelity};

#[test]
fn reproduces_fig2_table1_and_fig3() {
    let dir = tempfile::tempdir().unwrap();
    let rep = reproduce(dir.path(), Fidelity::Quick).unwrap();

    // Fig. 2: the peak error is ≈ 0.44° per arcsec of first harmonic, as eq. (11) predicts.
    for (i, amp) in rep.fig2.amplitudes_arcsec.iter().enumerate() {
        let peak = rep.fig2.peak_deg(i);
        let analytic = rep.fig2.analytic_peak_deg[i];
        assert!(
            (peak - analytic).abs() < 0.03 * analytic,
            "{amp}″: {peak}° vs {analytic}°"
        );
        assert!(
            (peak / amp - 0.44).abs() < 0.02,
            "{amp}″: {}°/″",
            peak / amp
        );
    }

    // Table 1: uncompensated ≈ 0.49° off; compensated and bidirectional at the noise floor
    // (σ ≈ 19″ for 10 min at ARW 0.0003°/√h, ≈ 25″ for the quick 6-min runs).
    let t = &rep.table1;
    assert_eq!(t.len(), 4);
    assert!(
        t[0].mean_error_deg > 0.45 && t[0].mean_error_deg < 0.53,
        "{:?}",
        t[0]
    );
    for row in &t[1..] {
        assert!(row.mean_error_deg.abs() * 3600.0 < 60.0, "{row:?}");
        assert!(row.std_arcsec > 3.0 && row.std_arcsec < 80.0, "{row:?}");
    }

    // Fig. 3: the calibrated curve follows eq. (12) (without A0) to a few hundredths of ″.
    assert!(
        rep.fig3.max_abs_difference_arcsec < 0.06,
        "{}",
        rep.fig3.max_abs_difference_arcsec
    );

    for f in [
        "fig2.csv",
        "fig2.svg",
        "table1.csv",
        "fig3.csv",
        "fig3.svg",
        "reproduction.json",
    ] {
        let text = std::fs::read_to_string(dir.path().join(f)).unwrap();
        assert!(text.len() > 100, "{f}");
    }
    // Existing files are not overwritten.
    assert!(reproduce(dir.path(), Fidelity::Quick).is_err());
}
