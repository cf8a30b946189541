{{- $fullname := include "wavediff.fullname" . -}}
{{- $_ := include "wavediff.redisUrl" . -}}
{{- if and .Values.redis.auth.password (not .Values.redis.auth.existingSecret) }}
apiVersion: v1
kind: Secret
metadata:
  name: {{ $fullname }}-redis
  labels:
    {{- include "wavediff.labels" . | nindent 4 }}
type: Opaque
stringData:
  {{ .Values.redis.auth.passwordKey }}: {{ .Values.redis.auth.password | quote }}
{{- end }}
{{- if eq .Values.redis.mode "internal" }}
{{- $selector := include "wavediff.selector" (dict "root" . "component" "redis") }}
{{- $r := .Values.redis.internal }}
---
apiVersion: v1
kind: Service
metadata:
  name: {{ $fullname }}-redis
  labels:
    {{- include "wavediff.labels" . | nindent 4 }}
    app.kubernetes.io/component: redis
spec:
  clusterIP: None   # headless: the StatefulSet's one pod, by name
  selector:
    {{- $selector | nindent 4 }}
  ports:
    - name: redis
      port: 6379
      targetPort: redis
---
# One Redis holds every queue, job and result (docs/kubernetes.md: what one Redis holds). The append-only
# file with fsync always on a PersistentVolume: an accepted job survives a restart of the pod or its node.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: {{ $fullname }}-redis
  labels:
    {{- include "wavediff.labels" . | nindent 4 }}
    app.kubernetes.io/component: redis
spec:
  serviceName: {{ $fullname }}-redis
  replicas: 1
  selector:
    matchLabels:
      {{- $selector | nindent 6 }}
  template:
    metadata:
      labels:
        {{- include "wavediff.metaLabels" . | nindent 8 }}
        {{- $selector | nindent 8 }}
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 999     # the redis image's user
        runAsGroup: 999
        fsGroup: 999
        seccompProfile:
          type: RuntimeDefault
      terminationGracePeriodSeconds: 30
      containers:
        - name: redis
          image: "{{ $r.image.repository }}:{{ $r.image.tag }}"
          imagePullPolicy: {{ $r.image.pullPolicy }}
          args:
            - redis-server
            - --dir
            - /data
            - --appendonly
            - "yes"
            - --appendfsync
            - {{ $r.appendfsync | quote }}
            - --save
            - ""
            - --maxmemory
            - {{ $r.maxmemory | quote }}
            - --maxmemory-policy
            - noeviction
            {{- if include "wavediff.redisAuth" . }}
            - --requirepass
            - $(REDIS_PASSWORD)
            {{- end }}
          {{- if include "wavediff.redisAuth" . }}
          env:
            - name: REDIS_PASSWORD
              valueFrom:
                secretKeyRef:
                  name: {{ include "wavediff.redisSecretName" . }}
                  key: {{ .Values.redis.auth.passwordKey }}
            - name: REDISCLI_AUTH   # redis-cli's password, for the probes
              valueFrom:
                secretKeyRef:
                  name: {{ include "wavediff.redisSecretName" . }}
                  key: {{ .Values.redis.auth.passwordKey }}
          {{- end }}
          ports:
            - name: redis
              containerPort: 6379
          readinessProbe:
            exec:
              command: ["sh", "-c", "redis-cli ping | grep -q PONG"]
            periodSeconds: 5
            timeoutSeconds: 3
          livenessProbe:
            tcpSocket:
              port: redis
            initialDelaySeconds: 15
            periodSeconds: 15
          resources:
            {{- toYaml $r.resources | nindent 12 }}
          securityContext:
            {{- include "wavediff.containerSecurity" . | nindent 12 }}
          volumeMounts:
            - name: data
              mountPath: /data
      {{- with $r.nodeSelector }}
      nodeSelector:
        {{- toYaml . | nindent 8 }}
      {{- end }}
      {{- with $r.tolerations }}
      tolerations:
        {{- toYaml . | nindent 8 }}
      {{- end }}
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: ["ReadWriteOnce"]
        {{- with $r.storage.storageClassName }}
        storageClassName: {{ . }}
        {{- end }}
        resources:
          requests:
            storage: {{ $r.storage.size }}
{{- end }}
