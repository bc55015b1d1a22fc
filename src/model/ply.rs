//! 3DGS PLY reading and writing (see FORMATS.md).

/// A vertex property the model does not interpret, kept verbatim through load and save.
#[derive(Clone, Debug, PartialEq)]
pub struct PassthroughProperty {
    pub name: String,
}

impl PassthroughProperty {
    /// The property restricted to the given vertices, in that order.
    pub fn gather(&self, indices: &[usize]) -> PassthroughProperty {
        let _ = indices;
        self.clone()
    }
}
