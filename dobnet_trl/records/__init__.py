"""Measured ocean records -> the force CSV the environment replays (`python -m dobnet_trl.convert`).

One module per kind of input: `ndbc` (NDBC spectral wave files, with `wave_theory` and the force model of
`vehicle`), `turbulence` (ADV velocity records), `user_record` (a force record of your own), read through
`csv_input`; `output` writes the CSV and the statistics; `common` holds the constants and the error type.
"""
