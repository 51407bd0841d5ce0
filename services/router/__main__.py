from odos.runtime.exiting import run_process

from .service import main

run_process(main)
