# Regression bars: the README's headline numbers of every shipped scenario on fixed seeds.
#
# Each entry is one in-process run (`load_scenario(name, seed=seed)`, `run_inprocess`,
# `compute_metrics(scn.metrics_spec(), ...)`); tests/test_regression_bars.py re-runs it and fails
# when a metric moved by more than its tolerance (below). The paper's bars are acceptance bars
# in tests/test_paper_results.py; these catch a change that keeps the paper's bars but loses
# what the project reaches (e.g. the filtered-x regressor fed the raw command).
#
# Update on purpose, never to make a test pass: when a change is meant to move these numbers,
# run `python scripts/pin_regression_bars.py` (after `source scripts/env.sh`), read the old/new
# values it prints, and commit this file with the reason in the commit message. A null is a
# run that did not converge (NaN).
#
# tolerances: how far a metric may move (either way) before its bar fails. They are as tight as
# the runs allow: the metrics are the same to the last bit with OpenBLAS's Haswell kernels
# (OPENBLAS_CORETYPE=Haswell) as with the machine's own (the per-sample loop is compiled
# numba code, no BLAS), so they only need to absorb changes that are not regressions; the
# filtered-x mutant (benchmarks/mutation_check.py) moves flying-height-1650's p-p after by
# several nm and fails them. Widen one only with the reason in the commit.
measured:
  date: '2026-12-21'
  commit: 2b03d6d
  command: python scripts/pin_regression_bars.py
tolerances:
  fh_pp_before_nm: 0.5
  fh_pp_after_nm: 0.5
  fh_variation_reduction_pct: 0.3
  fh_mean_error_after_nm: 0.1
  convergence_time_s: 0.025
  tracking_error_peak_nm: 2.0
  tracking_error_rms_nm: 0.3
  tracking_error_vs_disk_peak_nm: 2.0
  disk_deformation_pp_nm: 1.0
  hysteresis_width_open_pct: 0.05
  hysteresis_width_aic_pct: 0.05
  hysteresis_reduction_pct: 0.3
bars:
  flying-height-1650:
    1:
      fh_pp_before_nm: 1148.3765
      fh_pp_after_nm: 43.335
      fh_variation_reduction_pct: 96.2264
      fh_mean_error_after_nm: -0.0192
      convergence_time_s: 0.1667
    2:
      fh_pp_before_nm: 1188.3545
      fh_pp_after_nm: 41.5039
      fh_variation_reduction_pct: 96.5074
      fh_mean_error_after_nm: -0.0092
      convergence_time_s: 0.1444
    1001:
      fh_pp_before_nm: 1210.022
      fh_pp_after_nm: 46.0815
      fh_variation_reduction_pct: 96.1917
      fh_mean_error_after_nm: -0.0186
      convergence_time_s: 0.1111
  flying-height-800:
    1:
      fh_pp_before_nm: 1148.3765
      fh_pp_after_nm: 22.2778
      fh_variation_reduction_pct: 98.0601
      fh_mean_error_after_nm: -0.0372
      convergence_time_s: 0.3444
    2:
      fh_pp_before_nm: 1188.3545
      fh_pp_after_nm: 21.3623
      fh_variation_reduction_pct: 98.2024
      fh_mean_error_after_nm: 0.0311
      convergence_time_s: 0.3333
    1001:
      fh_pp_before_nm: 1210.022
      fh_pp_after_nm: 22.8882
      fh_variation_reduction_pct: 98.1084
      fh_mean_error_after_nm: -0.0107
      convergence_time_s: 0.3444
  hysteresis-50um:
    1:
      hysteresis_width_open_pct: 15.09
      hysteresis_width_aic_pct: 0.8388
      hysteresis_reduction_pct: 94.4416
    1001:
      hysteresis_width_open_pct: 15.0904
      hysteresis_width_aic_pct: 0.8455
      hysteresis_reduction_pct: 94.397
  hysteresis-5um:
    1:
      hysteresis_width_open_pct: 6.9588
      hysteresis_width_aic_pct: 0.4399
      hysteresis_reduction_pct: 93.6787
    1001:
      hysteresis_width_open_pct: 6.9439
      hysteresis_width_aic_pct: 0.4599
      hysteresis_reduction_pct: 93.3775
  tracking:
    1:
      tracking_error_peak_nm: 28.3006
      tracking_error_rms_nm: 7.5525
      tracking_error_vs_disk_peak_nm: 32.8644
      disk_deformation_pp_nm: 2013.855
    2:
      tracking_error_peak_nm: 23.5618
      tracking_error_rms_nm: 7.451
      tracking_error_vs_disk_peak_nm: 28.5083
      disk_deformation_pp_nm: 2019.043
    1001:
      tracking_error_peak_nm: 26.6956
      tracking_error_rms_nm: 7.8239
      tracking_error_vs_disk_peak_nm: 33.3179
      disk_deformation_pp_nm: 2034.6069
