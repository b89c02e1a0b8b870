# The documentation site: Doxygen's XML over include/ and the guides in docs/, one HTML site through Sphinx with
# Breathe (the C++ reference), MyST (Markdown) and autodoc (the Python module). `cmake --build build --target docs`
# writes build/docs/html; the test docs_build builds the same with every warning an error.
find_package(Doxygen)
find_program(DARKHOLE_SPHINX_BUILD sphinx-build)
if(NOT DOXYGEN_FOUND OR NOT DARKHOLE_SPHINX_BUILD)
  message(FATAL_ERROR "the documentation needs doxygen and sphinx-build with Breathe and MyST (Debian: apt-get install "
                      "doxygen python3-sphinx python3-breathe python3-myst-parser; scripts/install-deps.sh installs them), "
                      "or -DDARKHOLE_BUILD_DOCS=OFF")
endif()
find_package(Python3 REQUIRED COMPONENTS Interpreter)

set(DARKHOLE_DOCS_DIR ${CMAKE_CURRENT_BINARY_DIR})
configure_file(Doxyfile.in ${DARKHOLE_DOCS_DIR}/Doxyfile @ONLY)
set(docs_command ${CMAKE_COMMAND} -DDOXYGEN=${DOXYGEN_EXECUTABLE} -DSPHINX_BUILD=${DARKHOLE_SPHINX_BUILD}
    -DDOXYFILE=${DARKHOLE_DOCS_DIR}/Doxyfile -DDOCS_SOURCE=${CMAKE_CURRENT_SOURCE_DIR} -DDOCS_BINARY=${DARKHOLE_DOCS_DIR}
    -DVERSION=${PROJECT_VERSION} -DPYTHONPATH=$<$<TARGET_EXISTS:darkhole_python>:${CMAKE_BINARY_DIR}/python>
    -P ${CMAKE_CURRENT_SOURCE_DIR}/tools/build_docs.cmake)
add_custom_target(docs COMMAND ${docs_command} COMMENT "Building the documentation site into ${DARKHOLE_DOCS_DIR}/html" VERBATIM)
if(TARGET darkhole_python)
  add_dependencies(docs darkhole_python)
endif()

if(DARKHOLE_BUILD_TESTS)
  add_test(NAME docs_build COMMAND ${docs_command})
  # started early, so that it does not run alone at the end (58 s under the sanitizers, 2026-12-24)
  set_tests_properties(docs_build PROPERTIES COST 5000)
  if(DARKHOLE_SANITIZE AND TARGET darkhole_python)
    # autodoc imports the sanitized extension into an unsanitized interpreter, as the Python tests do
    set_tests_properties(docs_build PROPERTIES ENVIRONMENT "${DARKHOLE_PYTHON_TEST_ENV}")
  endif()
endif()

if(DARKHOLE_BUILD_TESTS AND TARGET darkhole_program)
  # every code block of README.md and docs/ marked <!-- runnable --> runs, at the reduced size its marker gives
  add_test(NAME docs_commands COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/tools/run_doc_commands.py ${PROJECT_SOURCE_DIR}
                                      $<TARGET_FILE:darkhole_program> ${CMAKE_CURRENT_BINARY_DIR}/commands
                                      $<$<TARGET_EXISTS:darkhole_python>:${CMAKE_BINARY_DIR}/python>)
  set_tests_properties(docs_commands PROPERTIES COST 4000)
  if(DARKHOLE_SANITIZE AND TARGET darkhole_python)
    set_tests_properties(docs_commands PROPERTIES ENVIRONMENT "${DARKHOLE_PYTHON_TEST_ENV}")
  endif()
endif()
