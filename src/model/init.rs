//! Initial Gaussians: from SfM points, or random inside the cameras' view frusta.
