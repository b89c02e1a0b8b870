#pragma once
// Library exceptions and the always-on input checks that raise them.

#include <sstream>
#include <string_view>
#include <stdexcept>
#include <string>
#include <utility>

namespace darkhole {

/// Base of every exception the library throws for a violated precondition.
class Error : public std::runtime_error {
public:
    using std::runtime_error::runtime_error;
};

/// A file that is missing, unreadable, malformed or cannot be written.
class FileError : public Error {
public:
    using Error::Error;
};

namespace detail {

/// Builds "darkhole: <argument>: expected <what>[, got <value>]" and throws it; kept cold so checks stay cheap.
template <class E = Error, class... Got>
[[noreturn]] [[gnu::cold]] [[gnu::noinline]] void fail(std::string_view argument, std::string_view expected,
                                                      const Got&... got) {
    std::ostringstream message;
    message << "darkhole: " << argument << ": expected " << expected;
    if constexpr (sizeof...(Got) > 0) {
        message << ", got ";
        (message << ... << got);
    }
    throw E(message.str());
}

/// Throws `darkhole::Error` naming `argument` unless `ok`.
template <class... Got>
inline void require(bool ok, std::string_view argument, std::string_view expected, const Got&... got) {
    if (!ok) [[unlikely]]
        fail(argument, expected, got...);
}

/// Throws `darkhole::Error` unless `got == expected`: "expected <expected> <what>, got <got>".
template <class Count>
inline void require_count(Count got, Count expected, std::string_view argument, std::string_view what) {
    if (got != expected) [[unlikely]]
        fail(argument, std::to_string(expected) + " " + std::string(what), got);
}

}  // namespace detail
}  // namespace darkhole
