angiomesh_module(levelset
  SOURCES levelset.cpp
  DEPS angiomesh::util)
