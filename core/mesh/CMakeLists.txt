# CGAL headers stay inside report_cgal.cpp.
angiomesh_module(mesh
  SOURCES io.cpp report.cpp
  DEPS angiomesh::util OpenMeshCore
  PRIVATE_DEPS CGAL::CGAL ZLIB::ZLIB)
