from odos.runtime.exiting import run_process

run_process(f"{__package__}.service:main")
