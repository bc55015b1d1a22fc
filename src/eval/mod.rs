//! Segmentation and image metrics (`unilift eval`).
