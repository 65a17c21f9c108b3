#pragma once
// Mesh files: OBJ (polygons kept), PLY (ASCII or binary; per-face integer properties read and
// written, binary little-endian on write), OFF, legacy VTK polydata and VTP (XML; ASCII, base64
// binary and zlib-compressed appended data), STL (ASCII or binary; triangles only, polygons are
// fan-triangulated on write). The format is chosen by extension.
//
// Throws angiomesh::InvalidInput (stage "mesh") naming the file and what is wrong: unknown
// extension, bad header, truncated data, index out of range, non-finite coordinates, no faces.
// A missing file is Error(kNotFound). Counts in headers are checked against the file size before
// anything is allocated.
#include "angiomesh/mesh/mesh.h"

#include <filesystem>

namespace angiomesh::mesh {

PolygonSoup read(const std::filesystem::path& path);
void write(const PolygonSoup& soup, const std::filesystem::path& path);

// Conversions. to_trimesh/to_polymesh throw InvalidInput if the soup is not an oriented 2-manifold
// (OpenMesh rejects such faces); the message counts the faces that could not be added.
// to_trimesh fan-triangulates polygons (each triangle keeps its polygon's face_ints). Both copy
// face_ints["<name>"] into an int face property "f:<name>".
TriMesh to_trimesh(const PolygonSoup& soup);
PolyMesh to_polymesh(const PolygonSoup& soup);
PolygonSoup to_soup(const TriMesh& mesh);
PolygonSoup to_soup(const PolyMesh& mesh);  // copies int face properties named "f:<name>"

}  // namespace angiomesh::mesh
