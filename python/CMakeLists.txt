# The Python extension `darkhole` (pybind11): built into ${CMAKE_BINARY_DIR}/python/darkhole, so that
# PYTHONPATH=${CMAKE_BINARY_DIR}/python imports it; `cmake --install` puts it in the system Python's dist-packages.
# Debian's numpy, pytest and pybind11 are the system interpreter's, so the extension is built for it.
if(NOT DEFINED Python3_EXECUTABLE AND EXISTS /usr/bin/python3)
  set(Python3_EXECUTABLE /usr/bin/python3)
endif()
find_package(Python3 COMPONENTS Interpreter Development.Module)
find_package(pybind11 CONFIG)
if(NOT Python3_FOUND OR NOT pybind11_FOUND)
  message(WARNING "darkhole: Python 3 development files or pybind11 not found; the Python bindings are not built "
                  "(scripts/install-deps.sh installs python3-dev and pybind11-dev)")
  return()
endif()

set(package_dir ${CMAKE_BINARY_DIR}/python/darkhole)
# The bindings compile as an object library (one unity batch: the seven sources instantiate the same darkhole and
# Eigen templates, which a batch compiles once; their file-local helpers have distinct names), linked to interface
# targets only, so they start compiling at once instead of waiting for the compiled experiment the module links.
add_library(darkhole_python_objects OBJECT src/module.cpp src/bind_optics.cpp src/bind_control.cpp src/bind_band.cpp src/bind_instrument.cpp src/bind_registration.cpp src/bind_experiment.cpp)
target_link_libraries(darkhole_python_objects PUBLIC darkhole::experiment pybind11::module)
target_compile_definitions(darkhole_python_objects PUBLIC DARKHOLE_EXPERIMENT_COMPILED DARKHOLE_VERSION="${PROJECT_VERSION}")
set_target_properties(darkhole_python_objects PROPERTIES POSITION_INDEPENDENT_CODE ON CXX_VISIBILITY_PRESET hidden
                      VISIBILITY_INLINES_HIDDEN ON UNITY_BUILD ON UNITY_BUILD_BATCH_SIZE 0)
pybind11_add_module(darkhole_python MODULE NO_EXTRAS $<TARGET_OBJECTS:darkhole_python_objects>)
set_target_properties(darkhole_python PROPERTIES OUTPUT_NAME _darkhole LIBRARY_OUTPUT_DIRECTORY ${package_dir})
target_link_libraries(darkhole_python PRIVATE darkhole::experiment_compiled)
# the package's Python files and its type stubs beside the extension, so that PYTHONPATH=build/python is the package
set(package_files __init__.py __init__.pyi _darkhole.pyi py.typed progress.py options.py)
list(TRANSFORM package_files PREPEND ${CMAKE_CURRENT_SOURCE_DIR}/darkhole/ OUTPUT_VARIABLE package_sources)
add_custom_command(TARGET darkhole_python POST_BUILD
                   COMMAND ${CMAKE_COMMAND} -E copy_if_different ${package_sources} ${package_dir})

# where the system's Python finds packages under the install prefix: lib/python3.X/site-packages, which Debian's
# interpreter reads as lib/python3.X/dist-packages (under /usr/local by default)
execute_process(COMMAND ${Python3_EXECUTABLE} -c
                  "import sysconfig; p = sysconfig.get_path('platlib', 'posix_prefix', vars={'base': '', 'platbase': ''}).lstrip('/'); print(p.replace('site-packages', 'dist-packages') if 'dist-packages' in sysconfig.get_path('platlib') else p)"
                OUTPUT_VARIABLE python_site OUTPUT_STRIP_TRAILING_WHITESPACE)
set(DARKHOLE_PYTHON_INSTALL_DIR ${python_site} CACHE STRING "where `cmake --install` puts the darkhole package, relative to the prefix")
# OPTIONAL: installing the headers alone (the extension not built) is not an error
install(TARGETS darkhole_python LIBRARY DESTINATION ${DARKHOLE_PYTHON_INSTALL_DIR}/darkhole OPTIONAL)
install(FILES ${package_sources} DESTINATION ${DARKHOLE_PYTHON_INSTALL_DIR}/darkhole)

if(DARKHOLE_BUILD_TESTS)
  # The sanitized build loads the extension into an unsanitized interpreter: the sanitizer runtime must be loaded
  # first, and the interpreter's own allocations are not ours to report.
  set(test_env PYTHONPATH=${CMAKE_BINARY_DIR}/python)
  if(DARKHOLE_BUILD_EXAMPLES)  # the `darkhole` program (examples/, configured after this directory)
    list(APPEND test_env DARKHOLE_PROGRAM=$<TARGET_FILE:darkhole_program>)
  endif()
  if(DARKHOLE_SANITIZE)
    # libstdc++ right after the runtime: else ASan's __cxa_throw interceptor finds no real one to call
    execute_process(COMMAND ${CMAKE_CXX_COMPILER} -print-file-name=libasan.so OUTPUT_VARIABLE asan OUTPUT_STRIP_TRAILING_WHITESPACE)
    execute_process(COMMAND ${CMAKE_CXX_COMPILER} -print-file-name=libstdc++.so OUTPUT_VARIABLE libstdcxx OUTPUT_STRIP_TRAILING_WHITESPACE)
    list(APPEND test_env "LD_PRELOAD=${asan} ${libstdcxx}" ASAN_OPTIONS=detect_leaks=0:exitcode=86)
  endif()
  # the docs' autodoc imports the module the same way
  set(DARKHOLE_PYTHON_TEST_ENV "${test_env}" PARENT_SCOPE)
  # the experiments assembled from the parts and on instruments written in Python in a test of their own, so that the
  # two halves of the Python tests run side by side
  set(python_parts_tests test_experiment_from_parts.py test_own_instrument.py test_bench_parts.py)
  set(python_ignored --ignore=${CMAKE_CURRENT_SOURCE_DIR}/tests/matrix --ignore=${CMAKE_CURRENT_SOURCE_DIR}/tests/notebook)
  set(python_parts)
  foreach(test IN LISTS python_parts_tests)
    list(APPEND python_ignored --ignore=${CMAKE_CURRENT_SOURCE_DIR}/tests/${test})
    list(APPEND python_parts ${CMAKE_CURRENT_SOURCE_DIR}/tests/${test})
  endforeach()
  add_test(NAME python_tests COMMAND ${Python3_EXECUTABLE} -m pytest -q -p no:cacheprovider ${python_ignored} ${CMAKE_CURRENT_SOURCE_DIR}/tests)
  add_test(NAME python_parts COMMAND ${Python3_EXECUTABLE} -m pytest -q -p no:cacheprovider ${python_parts})
  set_tests_properties(python_parts PROPERTIES ENVIRONMENT "${test_env}" COST 9500)
  # the tutorial notebook in a Jupyter kernel, beside the other Python tests (it runs three experiments)
  add_test(NAME python_notebook COMMAND ${Python3_EXECUTABLE} -m pytest -q -p no:cacheprovider ${CMAKE_CURRENT_SOURCE_DIR}/tests/notebook)
  set_tests_properties(python_notebook PROPERTIES ENVIRONMENT "${test_env}" COST 9000)
  # started first: it is one of the longest tests and would otherwise run alone at the end
  set_tests_properties(python_tests PROPERTIES ENVIRONMENT "${test_env}" COST 10000)
  if(DARKHOLE_BUILD_EXAMPLES)
    # the capability matrix's cells again through run_experiment, after `darkhole run` has run them all (the fixture);
    # in two halves, one a core (the whole took 187 s under the sanitizers)
    foreach(part 1 2)
      add_test(NAME python_matrix_${part}of2 COMMAND ${Python3_EXECUTABLE} -m pytest -q -p no:cacheprovider ${CMAKE_CURRENT_SOURCE_DIR}/tests/matrix)
      set_tests_properties(python_matrix_${part}of2 PROPERTIES ENVIRONMENT "${test_env};DARKHOLE_MATRIX=${CMAKE_BINARY_DIR}/examples;DARKHOLE_MATRIX_PART=${part}/2"
                                                               FIXTURES_REQUIRED darkhole_matrix COST 8000)
    endforeach()
  endif()
endif()
