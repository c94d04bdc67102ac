// Clang's thread-safety attributes as macros (the names follow abseil's
// absl/base/thread_annotations.h). With clang and -Wthread-safety (CMake option
// AR3L_THREAD_SAFETY, part of `make test`) the compiler checks that every field annotated
// AR3L_GUARDED_BY(mu) is only touched with `mu` held; with other compilers they expand to
// nothing. Use them with ar3l::Mutex (common/mutex.h): std::mutex itself carries no
// capability attribute in libstdc++.
#pragma once

#if defined(__clang__)
#define AR3L_THREAD_ANNOTATION(x) __attribute__((x))
#else
#define AR3L_THREAD_ANNOTATION(x)
#endif

#define AR3L_CAPABILITY(name) AR3L_THREAD_ANNOTATION(capability(name))
#define AR3L_SCOPED_CAPABILITY AR3L_THREAD_ANNOTATION(scoped_lockable)
#define AR3L_GUARDED_BY(mu) AR3L_THREAD_ANNOTATION(guarded_by(mu))
#define AR3L_PT_GUARDED_BY(mu) AR3L_THREAD_ANNOTATION(pt_guarded_by(mu))
#define AR3L_ACQUIRED_AFTER(...) AR3L_THREAD_ANNOTATION(acquired_after(__VA_ARGS__))
#define AR3L_ACQUIRED_BEFORE(...) AR3L_THREAD_ANNOTATION(acquired_before(__VA_ARGS__))
#define AR3L_REQUIRES(...) AR3L_THREAD_ANNOTATION(requires_capability(__VA_ARGS__))
#define AR3L_EXCLUDES(...) AR3L_THREAD_ANNOTATION(locks_excluded(__VA_ARGS__))
#define AR3L_ACQUIRE(...) AR3L_THREAD_ANNOTATION(acquire_capability(__VA_ARGS__))
#define AR3L_RELEASE(...) AR3L_THREAD_ANNOTATION(release_capability(__VA_ARGS__))
#define AR3L_TRY_ACQUIRE(...) AR3L_THREAD_ANNOTATION(try_acquire_capability(__VA_ARGS__))
#define AR3L_RETURN_CAPABILITY(x) AR3L_THREAD_ANNOTATION(lock_returned(x))
#define AR3L_ASSERT_CAPABILITY(x) AR3L_THREAD_ANNOTATION(assert_capability(x))
#define AR3L_NO_THREAD_SAFETY_ANALYSIS AR3L_THREAD_ANNOTATION(no_thread_safety_analysis)
