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

/// A field frame read back from a `.vtr` file written by [`rectilinear`].
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    pub t: f64,
    pub x_faces: Vec<f64>,
    pub y_faces: Vec<f64>,
    /// (name, components, values: cell after cell, x fastest).
    pub arrays: Vec<(String, usize, Vec<f64>)>,
}

impl Frame {
    pub fn nx(&self) -> usize {
        self.x_faces.len() - 1
    }

    pub fn ny(&self) -> usize {
        self.y_faces.len() - 1
    }

    /// Component `c` of array `name`, a value per cell.
    pub fn component(&self, name: &str, c: usize) -> Option<Vec<f64>> {
        let (_, comps, v) = self.arrays.iter().find(|(n, _, _)| n == name)?;
        (c < *comps).then(|| v.iter().skip(c).step_by(*comps).copied().collect())
    }
}

/// The value of XML attribute `key` in `tag`.
fn attribute<'a>(tag: &'a str, key: &str) -> Option<&'a str> {
    let at = tag.find(&format!(" {key}=\""))? + key.len() + 3;
    let len = tag[at..].find('"')?;
    Some(&tag[at..at + len])
}

/// Reads a `.vtr` file of [`rectilinear`] (raw appended Float64 arrays with
/// 64-bit size headers); the message says what is malformed.
pub fn read_rectilinear(bytes: &[u8]) -> Result<Frame, String> {
    const MARKER: &[u8] = b"<AppendedData encoding=\"raw\">\n   _";
    let at = bytes
        .windows(MARKER.len())
        .position(|w| w == MARKER)
        .ok_or("no raw appended data")?
        + MARKER.len();
    let head = std::str::from_utf8(&bytes[..at]).map_err(|e| e.to_string())?;
    let read = |offset: usize| -> Result<Vec<f64>, String> {
        let start = at + offset;
        let size = bytes
            .get(start..start + 8)
            .ok_or("an array offset past the end")?;
        let size = u64::from_le_bytes(size.try_into().expect("8 bytes")) as usize;
        let data = bytes
            .get(start + 8..start + 8 + size)
            .ok_or("an array past the end of the file")?;
        Ok(data
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect())
    };
    let t = head
        .split("Name=\"TimeValue\"")
        .nth(1)
        .and_then(|rest| rest.split('>').nth(1))
        .and_then(|v| v.split('<').next())
        .and_then(|v| v.trim().parse().ok())
        .ok_or("no TimeValue")?;
    let mut arrays = Vec::new();
    let (mut x, mut y) = (None, None);
    for tag in head.split("<DataArray").skip(1) {
        let tag = tag.split('>').next().unwrap_or("");
        if attribute(tag, "format") != Some("appended") {
            continue;
        }
        let name = attribute(tag, "Name").ok_or("an array without a name")?;
        let comps: usize = attribute(tag, "NumberOfComponents")
            .and_then(|c| c.parse().ok())
            .ok_or("an array without NumberOfComponents")?;
        let offset: usize = attribute(tag, "offset")
            .and_then(|c| c.parse().ok())
            .ok_or("an array without an offset")?;
        let values = read(offset)?;
        match name {
            "x" => x = Some(values),
            "y" => y = Some(values),
            "z" => {}
            _ => arrays.push((name.to_string(), comps, values)),
        }
    }
    let (x_faces, y_faces) = (x.ok_or("no x coordinates")?, y.ok_or("no y coordinates")?);
    if x_faces.len() < 2 || y_faces.len() < 2 {
        return Err("fewer than two faces on an axis".into());
    }
    let cells = (x_faces.len() - 1) * (y_faces.len() - 1);
    if let Some((name, _, _)) = arrays.iter().find(|(_, c, v)| v.len() != c * cells) {
        return Err(format!("array {name} does not have a value per cell"));
    }
    Ok(Frame {
        t,
        x_faces,
        y_faces,
        arrays,
    })
}

/// The `(time, file)` entries of a `.pvd` collection of [`collection`].
pub fn read_collection(text: &str) -> Vec<(f64, String)> {
    text.split("<DataSet")
        .skip(1)
        .filter_map(|tag| {
            let t = attribute(tag, "timestep")?.parse().ok()?;
            Some((t, attribute(tag, "file")?.to_string()))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_reads_back_as_written() {
        let frame = FieldFrame {
            t: 2.5,
            x_faces: vec![0.0, 1.0, 3.0],
            y_faces: vec![0.0, 0.5, 0.75],
            scalars: vec![("phi", vec![0.5, 0.25, 0.125, 0.0625])],
            vectors: vec![(
                "u_solid",
                vec![1.0, 2.0, 3.0, 4.0],
                vec![5.0, 6.0, 7.0, 8.0],
            )],
        };
        let back = read_rectilinear(&rectilinear(&frame)).unwrap();
        assert_eq!(back.t, 2.5);
        assert_eq!((back.nx(), back.ny()), (2, 2));
        assert_eq!(back.y_faces, frame.y_faces);
        assert_eq!(back.component("phi", 0).unwrap(), frame.scalars[0].1);
        assert_eq!(back.component("u_solid", 1).unwrap(), frame.vectors[0].2);
        assert_eq!(back.component("u_solid", 3), None);
        let pvd = String::from_utf8(collection(&[(0.0, "a.vtr".into()), (10.0, "b.vtr".into())]))
            .unwrap();
        assert_eq!(
            read_collection(&pvd),
            vec![(0.0, "a.vtr".to_string()), (10.0, "b.vtr".to_string())]
        );
        let mut cut = rectilinear(&frame);
        cut.truncate(cut.len() - 60);
        assert!(read_rectilinear(&cut).is_err());
    }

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
