# docs/configuration.md is `darkhole config --describe`'s output: fails, saying how to regenerate it, when a key, a
# default, an accepted range or a meaning changed without the page.
execute_process(COMMAND ${PROGRAM} config --describe OUTPUT_VARIABLE generated ERROR_VARIABLE error RESULT_VARIABLE rc)
if(NOT rc EQUAL 0)
  message(FATAL_ERROR "darkhole config --describe failed (${rc}): ${error}")
endif()
file(READ ${PAGE} committed)
if(NOT generated STREQUAL committed)
  file(WRITE ${WORK}/configuration.md "${generated}")
  execute_process(COMMAND diff -u ${PAGE} ${WORK}/configuration.md)
  message(FATAL_ERROR "${PAGE} is out of date: darkhole config --describe > docs/configuration.md")
endif()
