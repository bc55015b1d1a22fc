//! Generated benchmark scenes with exact instance ground truth (`unilift synth`).
