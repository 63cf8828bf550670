//! ParaView-readable fields: VTK XML rectilinear grids (`.vtr`) with the
//! data appended raw (binary, little-endian, 64-bit size headers), and a
//! `.pvd` collection that lists them by time.
//!
//! Format: "VTK File Formats", VTK User's Guide (Kitware), XML formats,
//! RectilinearGrid and Collection. Every array is cell data of the grid
//! (nx × ny cells, x fastest); vectors have three components (z = 0).

use crate::diagnostics::FieldFrame;
use crate::fmt::number;

/// The `.vtr` file of `frame`.
pub fn rectilinear(frame: &FieldFrame) -> Vec<u8> {
    let nx = frame.x_faces.len() - 1;
    let ny = frame.y_faces.len() - 1;
    let extent = format!("0 {nx} 0 {ny} 0 0");
    let mut arrays: Vec<(String, usize, Vec<f64>)> = Vec::new();
    for (name, v) in &frame.scalars {
        arrays.push((name.to_string(), 1, v.clone()));
    }
    for (name, ux, uy) in &frame.vectors {
        let v = ux.iter().zip(uy).flat_map(|(a, b)| [*a, *b, 0.0]).collect();
        arrays.push((name.to_string(), 3, v));
    }
    let coords = [
        ("x", frame.x_faces.clone()),
        ("y", frame.y_faces.clone()),
        ("z", vec![0.0]),
    ];
    let mut xml = String::new();
    let mut data: Vec<u8> = Vec::new();
    let mut array = |xml: &mut String, name: &str, comps: usize, v: &[f64]| {
        xml.push_str(&format!(
            "        <DataArray type=\"Float64\" Name=\"{name}\" NumberOfComponents=\"{comps}\" \
             format=\"appended\" offset=\"{}\"/>\n",
            data.len()
        ));
        data.extend_from_slice(&((v.len() * 8) as u64).to_le_bytes());
        for x in v {
            data.extend_from_slice(&x.to_le_bytes());
        }
    };
    xml.push_str("<?xml version=\"1.0\"?>\n");
    xml.push_str(
        "<VTKFile type=\"RectilinearGrid\" version=\"1.0\" byte_order=\"LittleEndian\" \
         header_type=\"UInt64\">\n",
    );
    xml.push_str(&format!("  <RectilinearGrid WholeExtent=\"{extent}\">\n"));
    xml.push_str(&format!("    <Piece Extent=\"{extent}\">\n"));
    xml.push_str(&format!(
        "      <FieldData>\n        <DataArray type=\"Float64\" Name=\"TimeValue\" \
         NumberOfTuples=\"1\" format=\"ascii\">{}</DataArray>\n      </FieldData>\n",
        number(frame.t)
    ));
    xml.push_str("      <CellData Scalars=\"phi\" Vectors=\"u_solid\">\n");
    for (name, comps, v) in &arrays {
        array(&mut xml, name, *comps, v);
    }
    xml.push_str("      </CellData>\n      <Coordinates>\n");
    for (name, v) in &coords {
        array(&mut xml, name, 1, v);
    }
    xml.push_str("      </Coordinates>\n    </Piece>\n  </RectilinearGrid>\n");
    xml.push_str("  <AppendedData encoding=\"raw\">\n   _");
    let mut out = xml.into_bytes();
    out.extend_from_slice(&data);
    out.extend_from_slice(b"\n  </AppendedData>\n</VTKFile>\n");
    out
}

/// The `.pvd` collection of `(time, file)` entries (paths relative to it).
pub fn collection(entries: &[(f64, String)]) -> Vec<u8> {
    let mut xml = String::from(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"Collection\" version=\"1.0\" \
         byte_order=\"LittleEndian\">\n  <Collection>\n",
    );
    for (t, file) in entries {
        xml.push_str(&format!(
            "    <DataSet timestep=\"{}\" part=\"0\" file=\"{file}\"/>\n",
            number(*t)
        ));
    }
    xml.push_str("  </Collection>\n</VTKFile>\n");
    xml.into_bytes()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn appended_arrays_have_their_sizes_and_offsets() {
        let frame = FieldFrame {
            t: 1.5,
            x_faces: vec![0.0, 1.0, 3.0],
            y_faces: vec![0.0, 0.5],
            scalars: vec![("phi", vec![0.5, 0.25])],
            vectors: vec![("u_solid", vec![1.0, 2.0], vec![3.0, 4.0])],
        };
        let bytes = rectilinear(&frame);
        let marker = b"<AppendedData encoding=\"raw\">\n   _";
        let at = bytes
            .windows(marker.len())
            .position(|w| w == marker)
            .unwrap()
            + marker.len();
        let text = String::from_utf8_lossy(&bytes[..at]);
        assert!(text.contains("WholeExtent=\"0 2 0 1 0 0\""), "{text}");
        // phi: 2 values; u_solid: 2 × 3; x: 3; y: 2; z: 1.
        let mut offset = at;
        for (count, first) in [(2, 0.5), (6, 1.0), (3, 0.0), (2, 0.0), (1, 0.0)] {
            let size = u64::from_le_bytes(bytes[offset..offset + 8].try_into().unwrap());
            assert_eq!(size, count * 8);
            let v = f64::from_le_bytes(bytes[offset + 8..offset + 16].try_into().unwrap());
            assert_eq!(v, first);
            offset += 8 + size as usize;
        }
        assert!(bytes[offset..].starts_with(b"\n  </AppendedData>"));
        let pvd = String::from_utf8(collection(&[(0.0, "a.vtr".into()), (10.0, "b.vtr".into())]))
            .unwrap();
        assert!(
            pvd.contains("timestep=\"10\" part=\"0\" file=\"b.vtr\""),
            "{pvd}"
        );
    }
}
