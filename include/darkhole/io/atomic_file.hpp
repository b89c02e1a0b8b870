#pragma once
// Writes that never leave a half-written file: write to a temporary name beside the target, then rename.

#include <atomic>
#include <filesystem>
#include <string>
#include <system_error>
#include <unistd.h>

#include "darkhole/core/error.hpp"

namespace darkhole::detail {

/// A temporary path beside `target`; `commit()` renames it onto the target, otherwise it is removed.
class AtomicFile {
public:
    explicit AtomicFile(std::filesystem::path target) : target_(std::move(target)) {
        if (target_.empty()) fail<FileError>("output path", "a non-empty file name");
        static std::atomic<unsigned long> counter{0};
        const auto dir = target_.has_parent_path() ? target_.parent_path() : std::filesystem::path(".");
        std::error_code ec;
        if (!std::filesystem::is_directory(dir, ec))
            fail<FileError>(target_.string(), "an existing folder to write into");
        std::string name(1, '.');
        name.append(target_.filename().string()).append(".tmp-").append(std::to_string(::getpid()));
        name.append(1, '-').append(std::to_string(counter++));
        temporary_ = dir / name;
    }
    AtomicFile(const AtomicFile&) = delete;
    AtomicFile& operator=(const AtomicFile&) = delete;
    ~AtomicFile() {
        if (!committed_) {
            std::error_code ec;
            std::filesystem::remove(temporary_, ec);
        }
    }

    [[nodiscard]] const std::filesystem::path& temporary() const { return temporary_; }
    [[nodiscard]] const std::filesystem::path& target() const { return target_; }

    /// Moves the finished temporary file onto the target in one step.
    void commit() {
        std::error_code ec;
        std::filesystem::rename(temporary_, target_, ec);
        if (ec) fail<FileError>(target_.string(), "a writable destination", "rename failed: ", ec.message());
        committed_ = true;
    }

private:
    std::filesystem::path target_;
    std::filesystem::path temporary_;
    bool committed_ = false;
};

}  // namespace darkhole::detail

#include <fstream>

namespace darkhole {

/// Writes `text` to `path` atomically (temporary file beside it, then rename); throws `FileError`.
inline void write_text_file(const std::filesystem::path& path, const std::string& text) {
    detail::AtomicFile file(path);
    {
        std::ofstream out(file.temporary(), std::ios::binary);
        out << text;
        out.flush();
        if (!out) detail::fail<FileError>(path.string(), "a writable file (write failed)");
    }
    file.commit();
}

}  // namespace darkhole
