# skind in a container: the package in a venv, the configuration in /etc/skind.
# Real-time needs: docker run --cap-add sys_nice --cap-add ipc_lock --ulimit rtprio=99 \
#   --ulimit memlock=-1 --network host skind
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 VIRTUAL_ENV=/opt/skind \
    NUMBA_CACHE_DIR=/var/cache/skind
RUN python -m venv /opt/skind
ENV PATH=/opt/skind/bin:$PATH

WORKDIR /src
COPY pyproject.toml README.md ./
COPY skind ./skind
COPY hal ./hal
COPY drivers ./drivers
# The image runs the simulation by default (sim.toml: the pybullet backend and the emulated
# skin), which needs the `sim` extra (pybullet); `franka` lets the same image drive a real arm.
# A robot PC without the simulation installs only '.[franka]'.
RUN pip install --no-cache-dir '.[sim,franka]'

COPY config /etc/skind
RUN cp /etc/skind/sim.toml /etc/skind/skind.toml && useradd --system --no-create-home skind \
    && mkdir -p /var/cache/skind && chown skind /var/cache/skind
USER skind
# compile the numba kernels once, into the image's cache
RUN skind check-config /etc/skind/skind.toml --build
EXPOSE 7447
ENTRYPOINT ["skind"]
CMD ["run", "--config", "/etc/skind/skind.toml"]
