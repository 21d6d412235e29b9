"""The MuJoCo sweep (paper Sec. 4.3, 4.4, App. B): its grid (grid), its report (report) and the planned family H of
the HalfCheetah grid on standardised inputs (family_h)."""
