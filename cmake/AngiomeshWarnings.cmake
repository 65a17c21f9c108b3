# Warnings and sanitizers for angiomesh's own targets only (never global flags).
add_library(angiomesh_warnings INTERFACE)
add_library(angiomesh::warnings ALIAS angiomesh_warnings)
target_compile_options(angiomesh_warnings INTERFACE -Wall -Wextra -Wpedantic -Wshadow)
target_compile_features(angiomesh_warnings INTERFACE cxx_std_20)
if(ANGIOMESH_SANITIZE)
  target_compile_options(angiomesh_warnings INTERFACE -fsanitize=address,undefined -fno-omit-frame-pointer)
  target_link_options(angiomesh_warnings INTERFACE -fsanitize=address,undefined)
endif()

# angiomesh_target(<name>): C++20, warnings, sanitizers.
function(angiomesh_target name)
  target_link_libraries(${name} PRIVATE angiomesh::warnings)
  target_compile_features(${name} PUBLIC cxx_std_20)
endfunction()
