angiomesh_module(isosurface
  SOURCES isosurface.cpp
  DEPS angiomesh::levelset angiomesh::mesh)
