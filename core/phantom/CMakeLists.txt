angiomesh_module(phantom
  SOURCES phantom.cpp
  DEPS angiomesh::util)
