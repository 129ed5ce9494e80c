"""EMG-driven assistance, chapter 6: activation (section 6.1.1), muscle paths (6.1.2), the Hill
model (6.1.3), the dynamic module and the emg-admittance mode (6.1.4), the per-patient fit (6.2.2)."""
